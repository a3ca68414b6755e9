# The reconstruction service: frame validation, durable store, job scheduler, gRPC service.
add_library(ngpmpc_service STATIC
  src/frame_validation.cpp
  src/durable_file.cpp
  src/sqlite_db.cpp
  src/frame_store.cpp
  src/job_scheduler.cpp
  src/reflection_service.cpp
  src/service.cpp)
target_include_directories(ngpmpc_service PUBLIC include)
target_link_libraries(ngpmpc_service
  PUBLIC ngpmpc_recon ngpmpc_common ngpmpc_proto gRPC::grpc++
  PRIVATE ngpmpc_reflection_proto OpenSSL::Crypto SQLite::SQLite3 ZLIB::ZLIB spdlog::spdlog opencv_imgcodecs)
ngpmpc_target_defaults(ngpmpc_service)
target_compile_definitions(ngpmpc_service PRIVATE NGPMPC_VERSION="${PROJECT_VERSION}")
if(NGPMPC_FAULT_INJECTION)
  target_compile_definitions(ngpmpc_service PRIVATE NGPMPC_FAULT_INJECTION=1)
endif()
ngpmpc_layer(ngpmpc_service server)

add_executable(ngpmpc-server app/server_main.cpp)
target_link_libraries(ngpmpc-server PRIVATE ngpmpc_service spdlog::spdlog)
if(TARGET CLI11::CLI11)
  target_link_libraries(ngpmpc-server PRIVATE CLI11::CLI11)
endif()
ngpmpc_target_defaults(ngpmpc-server)

if(NGPMPC_BUILD_TESTS)
  # The store and the scheduler in one process (the gRPC service from outside: tests/service_test).
  ngpmpc_add_test(NAME server_test LABELS unit SOURCES test/store_scheduler_test.cpp
    LIBS ngpmpc_service opencv_imgcodecs SQLite::SQLite3)
endif()
