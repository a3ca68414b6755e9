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

# The reconstruction service: validation, durable store, scheduler, gRPC service.
add_library(ngpmpc_service STATIC
  src/frame_validation.cpp
  src/frame_store.cpp
  src/job_scheduler.cpp
  src/service.cpp)
target_include_directories(ngpmpc_service PUBLIC include)
target_link_libraries(ngpmpc_service
  PUBLIC ngpmpc_server ngpmpc_proto gRPC::grpc++
  PRIVATE gRPC::grpc++_reflection SQLite::SQLite3 ZLIB::ZLIB spdlog::spdlog opencv_imgcodecs)
ngpmpc_target_defaults(ngpmpc_service)

add_executable(ngpmpc-server app/server_main.cpp)
target_link_libraries(ngpmpc-server PRIVATE ngpmpc_service spdlog::spdlog)
if(TARGET CLI11::CLI11)
  target_link_libraries(ngpmpc-server PRIVATE CLI11::CLI11)
endif()
ngpmpc_target_defaults(ngpmpc-server)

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
