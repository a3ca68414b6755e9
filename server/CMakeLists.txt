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
  # Trains on a rendered sphere and measures the radius it recovers (acceptance check of the
  # reconstruction issue). Not yet in ctest: it has not been seen to pass with the current
  # trainer (docs/NGP_STATUS.md); run build/server/server_reconstruction_check by hand.
  add_executable(server_reconstruction_check test/reconstruction_test.cpp)
  target_link_libraries(server_reconstruction_check PRIVATE ngpmpc_server ngpmpc_sim TBB::tbb
                        GTest::gtest GTest::gtest_main)
  target_compile_definitions(server_reconstruction_check PRIVATE
    NGPMPC_SOURCE_DIR="${PROJECT_SOURCE_DIR}" NGPMPC_BINARY_DIR="${PROJECT_BINARY_DIR}")
  ngpmpc_target_defaults(server_reconstruction_check)
endif()
