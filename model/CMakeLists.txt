# The robot model: URDF and sphere model, forward kinematics, Jacobians, inverse kinematics.
# Both sides of the joint bus use it (the controller plans with it, the bridge reads its limits).
find_package(urdfdom REQUIRED)
find_package(yaml-cpp REQUIRED)

add_library(ngpmpc_model STATIC src/robot_model.cpp src/ik.cpp src/sphere_fit.cpp)
target_include_directories(ngpmpc_model PUBLIC include PRIVATE ${urdfdom_INCLUDE_DIRS})
target_link_libraries(ngpmpc_model PUBLIC ngpmpc_common Eigen3::Eigen
                                   PRIVATE ${urdfdom_LIBRARIES} yaml-cpp)
target_compile_definitions(ngpmpc_model PRIVATE
  NGPMPC_ROBOTS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/robots")
ngpmpc_target_defaults(ngpmpc_model)
ngpmpc_layer(ngpmpc_model model)
# Where the bundled robots live, for the programs and tests that read them directly.
set(NGPMPC_ROBOTS_DIR ${CMAKE_CURRENT_SOURCE_DIR}/robots PARENT_SCOPE)

if(NGPMPC_BUILD_TESTS)
  ngpmpc_add_test(NAME model_test LABELS unit SOURCES test/robot_model_test.cpp
    LIBS ngpmpc_model)
  target_compile_definitions(model_test PRIVATE NGPMPC_ROBOTS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/robots")
endif()
