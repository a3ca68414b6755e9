find_package(urdfdom REQUIRED)
find_package(yaml-cpp REQUIRED)

add_library(ngpmpc_robot STATIC
  src/bus_reach.cpp
  src/hand_eye.cpp
  src/camera/v4l2_camera.cpp
  src/camera/playback_camera.cpp
  src/joint_bus_master.cpp
  src/periodic_loop.cpp
  src/esdf_map.cpp
  src/ik.cpp
  src/mppi.cpp
  src/reach.cpp
  src/reach_controller.cpp
  src/robot_model.cpp
  src/scan_planner.cpp
  src/sphere_fit.cpp)
target_include_directories(ngpmpc_robot PUBLIC include PRIVATE ${urdfdom_INCLUDE_DIRS})
target_link_libraries(ngpmpc_robot PUBLIC ngpmpc_common ngpmpc_bus Threads::Threads Eigen3::Eigen
                                          opencv_core
                                   PRIVATE ${urdfdom_LIBRARIES} yaml-cpp TBB::tbb opencv_imgproc opencv_imgcodecs
                                           opencv_calib3d opencv_aruco)
target_compile_definitions(ngpmpc_robot PRIVATE
  NGPMPC_ROBOTS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/robots")
ngpmpc_target_defaults(ngpmpc_robot)

# The reconstruction server's C++ client.
add_library(ngpmpc_recon_client STATIC src/reconstruction_client.cpp)
target_include_directories(ngpmpc_recon_client PUBLIC include)
target_link_libraries(ngpmpc_recon_client PUBLIC ngpmpc_common ngpmpc_proto gRPC::grpc++
                                          PRIVATE ZLIB::ZLIB)
ngpmpc_target_defaults(ngpmpc_recon_client)

# The wrist scan over the joint bus, streaming to the server.
add_library(ngpmpc_scan STATIC src/scan_session.cpp)
target_link_libraries(ngpmpc_scan PUBLIC ngpmpc_robot ngpmpc_recon_client
                                  PRIVATE opencv_imgcodecs opencv_imgproc)
ngpmpc_target_defaults(ngpmpc_scan)

if(NGPMPC_BUILD_TESTS)
  ngpmpc_add_test(NAME robot_test LABELS unit
    SOURCES test/robot_model_test.cpp test/esdf_map_test.cpp test/mppi_test.cpp
            test/v4l2_camera_test.cpp
    LIBS ngpmpc_robot TBB::tbb opencv_imgproc opencv_imgcodecs)
  target_compile_definitions(robot_test PRIVATE NGPMPC_ROBOTS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/robots")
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
target_compile_definitions(ngpmpc-robot PRIVATE
  NGPMPC_ROBOTS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/robots")
ngpmpc_target_defaults(ngpmpc-robot)
