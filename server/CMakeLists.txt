add_library(ngpmpc_server STATIC
  src/ngp_model.cpp
  src/cpu_trainer.cpp
  src/training_data.cpp
  src/extraction.cpp
  src/reconstruct.cpp)
target_include_directories(ngpmpc_server PUBLIC include)
target_link_libraries(ngpmpc_server
  PUBLIC ngpmpc_common Eigen3::Eigen nlohmann_json::nlohmann_json opencv_core
  PRIVATE TBB::tbb OpenVDB::openvdb opencv_imgcodecs opencv_imgproc)
ngpmpc_target_defaults(ngpmpc_server)

if(NGPMPC_BUILD_TESTS)
  ngpmpc_add_test(NAME server_test LABELS unit
    SOURCES test/ngp_model_test.cpp test/extraction_test.cpp
    LIBS ngpmpc_server ngpmpc_sim TBB::tbb)
  # Trains on a rendered sphere and measures the radius it recovers.
  ngpmpc_add_test(NAME server_reconstruction_test LABELS slow TIMEOUT 1800
    SOURCES test/reconstruction_test.cpp
    LIBS ngpmpc_server ngpmpc_sim TBB::tbb)
endif()
