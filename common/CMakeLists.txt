add_library(ngpmpc_common STATIC
  src/camera.cpp
  src/clock.cpp
  src/colmap_model.cpp
  src/dense_grid.cpp
  src/embree_device.cpp
  src/mesh_index.cpp
  src/number_list.cpp
  src/periodic_loop.cpp
  src/esdf_vdb.cpp
  src/image_header.cpp
  src/progress.cpp
  src/transforms_json.cpp
  src/triangle_mesh.cpp)
target_include_directories(ngpmpc_common PUBLIC include)
target_link_libraries(ngpmpc_common PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json embree
                                     PRIVATE OpenVDB::openvdb)
target_link_libraries(ngpmpc_common PUBLIC Threads::Threads)
ngpmpc_target_defaults(ngpmpc_common)
ngpmpc_layer(ngpmpc_common common)

if(NGPMPC_BUILD_TESTS)
  ngpmpc_add_test(NAME common_test LABELS unit
    SOURCES test/dense_grid_test.cpp test/camera_test.cpp test/transforms_json_test.cpp
            test/colmap_model_test.cpp
    LIBS ngpmpc_common)
endif()
