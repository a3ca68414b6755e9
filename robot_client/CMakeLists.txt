add_library(ngpmpc_robot STATIC
  src/bus_reach.cpp
  src/hand_eye.cpp
  src/camera/v4l2_camera.cpp
  src/camera/playback_camera.cpp
  src/joint_bus_master.cpp
  src/esdf_map.cpp
  src/mppi.cpp
  src/reach.cpp
  src/reach_controller.cpp
  src/scan_planner.cpp)
target_include_directories(ngpmpc_robot PUBLIC include)
target_link_libraries(ngpmpc_robot PUBLIC ngpmpc_model ngpmpc_common ngpmpc_bus Threads::Threads
                                          Eigen3::Eigen opencv_core
                                   PRIVATE yaml-cpp TBB::tbb opencv_imgproc opencv_imgcodecs
                                           opencv_calib3d opencv_aruco)
ngpmpc_target_defaults(ngpmpc_robot)
ngpmpc_layer(ngpmpc_robot robot)

# The reconstruction server's C++ client.
add_library(ngpmpc_recon_client STATIC src/reconstruction_client.cpp)
target_include_directories(ngpmpc_recon_client PUBLIC include)
target_link_libraries(ngpmpc_recon_client PUBLIC ngpmpc_common ngpmpc_proto gRPC::grpc++
                                          PRIVATE ZLIB::ZLIB)
ngpmpc_target_defaults(ngpmpc_recon_client)
ngpmpc_layer(ngpmpc_recon_client robot)

# The wrist scan over the joint bus, streaming to the server.
add_library(ngpmpc_scan STATIC src/scan_session.cpp)
target_link_libraries(ngpmpc_scan PUBLIC ngpmpc_robot ngpmpc_recon_client
                                  PRIVATE opencv_imgcodecs opencv_imgproc)
ngpmpc_target_defaults(ngpmpc_scan)
ngpmpc_layer(ngpmpc_scan robot)

if(NGPMPC_BUILD_TESTS)
  ngpmpc_add_test(NAME robot_test LABELS unit
    SOURCES test/esdf_map_test.cpp test/mppi_test.cpp test/v4l2_camera_test.cpp
    LIBS ngpmpc_robot TBB::tbb opencv_imgproc opencv_imgcodecs)
  target_compile_definitions(robot_test PRIVATE NGPMPC_ROBOTS_DIR="${NGPMPC_ROBOTS_DIR}")
  # Robot-side tests against the simulated world (ngpmpc_sim, a test dependency only): the scan
  # planner on the bundled scenes, hand-eye calibration from rendered board views, the cameras.
  ngpmpc_add_test(NAME robot_sim_test LABELS unit
    SOURCES test/scan_plan_test.cpp test/hand_eye_test.cpp test/camera_sources_test.cpp
    LIBS ngpmpc_robot ngpmpc_sim opencv_imgproc)
endif()

add_executable(ngpmpc-robot app/robot_main.cpp app/remote_reconstruct.cpp app/scan_command.cpp
                            app/calibrate_command.cpp)
# ngpmpc_sim: the simulated wrist camera (--camera sim:SCENE), the stand-in for a real one.
target_link_libraries(ngpmpc-robot PRIVATE ngpmpc_robot ngpmpc_scan ngpmpc_recon_client ngpmpc_sim
                                           ngpmpc_common spdlog::spdlog opencv_imgcodecs
                                           nlohmann_json::nlohmann_json)
if(TARGET CLI11::CLI11)
  target_link_libraries(ngpmpc-robot PRIVATE CLI11::CLI11)
endif()
target_compile_definitions(ngpmpc-robot PRIVATE NGPMPC_ROBOTS_DIR="${NGPMPC_ROBOTS_DIR}")
ngpmpc_target_defaults(ngpmpc-robot)
