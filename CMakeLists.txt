cmake_minimum_required(VERSION 3.25)
project(ngpmpc VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(NGPMPC_SANITIZE "Build with -fsanitize=address,undefined" OFF)
option(NGPMPC_NATIVE "Tune for this machine's CPU (-march=native)" ON)
option(NGPMPC_BUILD_TESTS "Build the test suite" ON)
option(NGPMPC_BUILD_BENCH "Build the benchmark programs" ON)
# Test builds only (the power-cut harness's guest server): NGPMPC_FAULT_SKIP_FILE_FSYNC=1 in the
# environment then skips the fsync of each durably written file, to show that the power-cut
# test detects a missing fsync. Never on in a build that is shipped.
option(NGPMPC_FAULT_INJECTION "Compile in the storage fault switches of the power-cut test" OFF)

list(APPEND CMAKE_MODULE_PATH "/usr/lib/x86_64-linux-gnu/cmake/OpenVDB")

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(TBB REQUIRED)
find_package(embree 3 REQUIRED)
find_package(OpenVDB REQUIRED)
find_package(assimp REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs calib3d aruco)
find_package(nlohmann_json REQUIRED)
find_package(CLI11 CONFIG QUIET)
find_package(spdlog REQUIRED)
find_package(Threads REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(OpenSSL REQUIRED)  # SHA-256 and constant-time compare of bearer tokens
find_package(SQLite3 REQUIRED)
find_package(ZLIB REQUIRED)

# Warnings-as-errors and the sanitizer apply to the project's own targets only.
function(ngpmpc_target_defaults target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Werror)
  # GCC 12 reports false "may be used uninitialized" warnings inside its own AVX-512 intrinsic
  # headers when Eigen is vectorised with -march=native (GCC bug 105593); the flag silences
  # only that diagnostic.
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    target_compile_options(${target} PRIVATE -Wno-maybe-uninitialized)
  endif()
  if(NGPMPC_NATIVE)
    target_compile_options(${target} PRIVATE -march=native)
  endif()
  if(NGPMPC_SANITIZE)
    # With the sanitizers GCC 12 turns the same intrinsic-header false positive into
    # -Wuninitialized; the Release build keeps that warning on.
    target_compile_options(${target} PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer
                                             -fno-sanitize-recover=undefined -Wno-uninitialized)
    target_link_options(${target} PRIVATE -fsanitize=address,undefined)
  endif()
endfunction()

include(cmake/Layers.cmake)

if(NGPMPC_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
endif()

# ngpmpc_add_test(NAME name LABELS l1 [l2] SOURCES ... LIBS ... [SERIAL])
# SERIAL: each discovered case runs alone (cases that start processes and measure time).
function(ngpmpc_add_test)
  cmake_parse_arguments(T "SERIAL" "NAME;TIMEOUT" "LABELS;SOURCES;LIBS" ${ARGN})
  add_executable(${T_NAME} ${T_SOURCES})
  target_link_libraries(${T_NAME} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main)
  ngpmpc_target_defaults(${T_NAME})
  target_compile_definitions(${T_NAME} PRIVATE
    NGPMPC_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    NGPMPC_BINARY_DIR="${PROJECT_BINARY_DIR}")
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 600)
  endif()
  set(serial FALSE)
  if(T_SERIAL)
    set(serial TRUE)
  endif()
  gtest_discover_tests(${T_NAME} PROPERTIES LABELS "${T_LABELS}" TIMEOUT ${T_TIMEOUT}
                       RUN_SERIAL ${serial}
                       DISCOVERY_TIMEOUT 60)
endfunction()

# Lowest layer first (cmake/Layers.cmake, docs/ARCHITECTURE.md).
add_subdirectory(proto)
add_subdirectory(common)
add_subdirectory(model)
add_subdirectory(firmware_bridge)
add_subdirectory(robot_client)
add_subdirectory(recon)
add_subdirectory(sim)
add_subdirectory(server)
add_subdirectory(cli)
if(NGPMPC_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(NGPMPC_BUILD_BENCH)
  add_subdirectory(bench)
endif()
ngpmpc_check_layers()
