add_library(ngpmpc_sim STATIC
  src/control_eval.cpp
  src/ground_truth.cpp
  src/mesh_shape.cpp
  src/metrics.cpp
  src/plots.cpp
  src/profile.cpp
  src/renderer.cpp
  src/scan_render.cpp
  src/scene.cpp
  src/shapes.cpp
  src/simulated_arm.cpp
  src/texture.cpp
  src/trajectory.cpp
  src/winding_number.cpp
  src/wrist_camera.cpp
  src/board_views.cpp
  src/scene_generator.cpp)
target_include_directories(ngpmpc_sim PUBLIC include)
target_link_libraries(ngpmpc_sim
  PUBLIC ngpmpc_common ngpmpc_model ngpmpc_robot ngpmpc_bridge Eigen3::Eigen nlohmann_json::nlohmann_json embree opencv_core
  PRIVATE TBB::tbb assimp::assimp opencv_imgproc opencv_imgcodecs)
ngpmpc_target_defaults(ngpmpc_sim)
ngpmpc_layer(ngpmpc_sim sim)

if(NGPMPC_BUILD_TESTS)
  ngpmpc_add_test(NAME sim_test LABELS unit
    SOURCES test/shapes_test.cpp test/scene_test.cpp test/mesh_shape_test.cpp
            test/ground_truth_test.cpp test/renderer_test.cpp test/texture_test.cpp
            test/scene_generator_test.cpp test/hard_profile_test.cpp
    LIBS ngpmpc_sim TBB::tbb opencv_imgcodecs)
  # The Table I metrics on the full 6.75 M-point grid of a bundled scene.
  ngpmpc_add_test(NAME sim_metrics_test LABELS slow SOURCES test/metrics_test.cpp
    LIBS ngpmpc_sim TBB::tbb)
  # Closed-loop control runs (seconds each).
  ngpmpc_add_test(NAME sim_control_test LABELS slow SOURCES test/control_eval_test.cpp
    LIBS ngpmpc_sim TBB::tbb)
endif()
