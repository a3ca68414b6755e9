# Tests that cross components: the ngpmpc command line end to end.
# The eval-suite test runs every step four times: 21 s in Release, 214 s under the sanitizers
# alone on 2 cores; the timeout leaves room for a loaded CI machine.
ngpmpc_add_test(NAME cli_test LABELS integration TIMEOUT 1200 SOURCES cli_test.cpp
  LIBS ngpmpc_common nlohmann_json::nlohmann_json)
target_compile_definitions(cli_test PRIVATE NGPMPC_CLI="$<TARGET_FILE:ngpmpc>")
add_dependencies(cli_test ngpmpc)

# Hardware-in-loop on the mock bus: ngpmpc-robot and ngpmpc-bridge as separate processes.
ngpmpc_add_test(NAME hil_test LABELS hil SERIAL SOURCES hil_test.cpp
  LIBS ngpmpc_sim ngpmpc_bus nlohmann_json::nlohmann_json)
target_compile_definitions(hil_test PRIVATE
  NGPMPC_CLI="$<TARGET_FILE:ngpmpc>"
  NGPMPC_BRIDGE="$<TARGET_FILE:ngpmpc-bridge>"
  NGPMPC_ROBOT="$<TARGET_FILE:ngpmpc-robot>")
add_dependencies(hil_test ngpmpc ngpmpc-bridge ngpmpc-robot)
# Under the sanitizers the controller runs several times slower: fewer rollouts keep its step
# inside the 20 ms period, in the reference run and over the bus alike.
if(NGPMPC_SANITIZE)
  target_compile_definitions(hil_test PRIVATE NGPMPC_HIL_PARTICLES=100 NGPMPC_HIL_TIMING_CHECKS=0)
else()
  target_compile_definitions(hil_test PRIVATE NGPMPC_HIL_PARTICLES=500 NGPMPC_HIL_TIMING_CHECKS=1)
endif()

# Kernel-interface tests: real SocketCAN (vcan) and V4L2 (vivid) inside a QEMU guest running
# Debian's kernel (tests/kernel). The guest binary is not a host test; the host test boots it.
# Not in the sanitizer build: under software emulation that would take far too long.
if(NOT NGPMPC_SANITIZE)
  add_executable(kernel_guest_test kernel_guest_test.cpp)
  target_link_libraries(kernel_guest_test PRIVATE ngpmpc_robot ngpmpc_bus nlohmann_json::nlohmann_json
                                                  GTest::gtest GTest::gtest_main)
  ngpmpc_target_defaults(kernel_guest_test)
  add_test(NAME KernelInterface.SocketCanAndV4l2InQemu
           COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/kernel/run_kernel_tests.sh
                   ${PROJECT_BINARY_DIR}/kernel-image ${PROJECT_SOURCE_DIR})
  set_tests_properties(KernelInterface.SocketCanAndV4l2InQemu PROPERTIES
    LABELS kernel TIMEOUT 1200 RUN_SERIAL TRUE SKIP_RETURN_CODE 77)
  add_dependencies(kernel_guest_test ngpmpc-bridge)
endif()

# The power-cut test (tests/kernel/run_power_cut.sh): ngpmpc-server in a QEMU guest on a virtio
# disk, killed mid-upload 20 times. About 10 minutes, so not part of the default suite: `make
# power-cut` runs it, and -DNGPMPC_POWER_CUT_TEST=ON registers it with ctest (label powercut).
add_executable(power_cut_client kernel/power_cut_client.cpp)
target_link_libraries(power_cut_client PRIVATE ngpmpc_recon_client ngpmpc_common opencv_core
                                               opencv_imgcodecs)
ngpmpc_target_defaults(power_cut_client)
option(NGPMPC_POWER_CUT_TEST "Register the power-cut test with ctest" OFF)
if(NGPMPC_POWER_CUT_TEST)
  add_test(NAME PowerCut.AcknowledgedFramesSurviveTwentyCuts
           COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/kernel/run_power_cut.sh
                   ${PROJECT_BINARY_DIR}/power-cut ${PROJECT_SOURCE_DIR}
                   $<TARGET_FILE:power_cut_client> 20)
  set_tests_properties(PowerCut.AcknowledgedFramesSurviveTwentyCuts PROPERTIES
    LABELS powercut TIMEOUT 3600 RUN_SERIAL TRUE SKIP_RETURN_CODE 77)
endif()

# The reconstruction server over gRPC on loopback, ngpmpc-server as a separate process.
ngpmpc_add_test(NAME service_test LABELS service SERIAL
  SOURCES service_test.cpp
  LIBS ngpmpc_recon_client ngpmpc_reflection_proto ngpmpc_common ZLIB::ZLIB opencv_core
       opencv_imgcodecs)
target_compile_definitions(service_test PRIVATE
  NGPMPC_CLI="$<TARGET_FILE:ngpmpc>"
  NGPMPC_SERVER="$<TARGET_FILE:ngpmpc-server>"
  NGPMPC_ROBOT="$<TARGET_FILE:ngpmpc-robot>")
add_dependencies(service_test ngpmpc ngpmpc-server ngpmpc-robot)

# libFuzzer target for the frame validation path, built with clang (GCC has no libFuzzer) under
# AddressSanitizer and UndefinedBehaviorSanitizer from the same sources as the server, and run
# for a bounded time over the committed seed corpus (tests/fuzz/corpus) in both suites.
find_program(NGPMPC_CLANGXX NAMES clang++ clang++-14)
set(fuzz_corpus ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus)
if(NGPMPC_CLANGXX)
  set(fuzzer ${CMAKE_CURRENT_BINARY_DIR}/fuzz/frame_fuzzer)
  set(fuzz_sources
    ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/frame_fuzzer.cpp
    ${PROJECT_SOURCE_DIR}/server/src/frame_validation.cpp
    ${PROJECT_SOURCE_DIR}/common/src/camera.cpp
    ${NGPMPC_PROTO_GEN_DIR}/reconstruction.pb.cc)
  add_custom_command(
    OUTPUT ${fuzzer}
    COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_CURRENT_BINARY_DIR}/fuzz
    COMMAND ${NGPMPC_CLANGXX} -std=c++20 -g -O1 -fsanitize=fuzzer,address,undefined
            -fno-sanitize-recover=undefined -Wall -Wextra -Werror
            -I${PROJECT_SOURCE_DIR}/server/include -I${PROJECT_SOURCE_DIR}/common/include
            -isystem ${NGPMPC_PROTO_GEN_DIR} -isystem /usr/include/eigen3
            -isystem /usr/include/opencv4 ${fuzz_sources} -o ${fuzzer}
            -lprotobuf -lopencv_imgcodecs -lopencv_core -lz -lpthread
    DEPENDS ${fuzz_sources} ${PROJECT_SOURCE_DIR}/server/include/ngpmpc/server/frame_validation.h
    COMMENT "clang++ -fsanitize=fuzzer: frame_fuzzer")
  add_custom_target(frame_fuzzer ALL DEPENDS ${fuzzer})
  add_test(NAME Fuzz.FrameValidation
           COMMAND ${CMAKE_COMMAND} -E env ASAN_OPTIONS=detect_leaks=0 UBSAN_OPTIONS=halt_on_error=1
                   ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/run_fuzzer.sh ${fuzzer}
                   ${CMAKE_CURRENT_BINARY_DIR}/fuzz_corpus ${fuzz_corpus} 30)
  set_tests_properties(Fuzz.FrameValidation PROPERTIES LABELS fuzz TIMEOUT 300)
else()
  message(WARNING "clang++ not found: the frame-validation fuzz target is not built")
endif()
add_executable(frame_fuzz_seeds fuzz/make_seeds.cpp)
target_link_libraries(frame_fuzz_seeds PRIVATE ngpmpc_proto_messages opencv_core opencv_imgcodecs
                                               ZLIB::ZLIB)
ngpmpc_target_defaults(frame_fuzz_seeds)

# The wrist scan with ngpmpc-bridge, ngpmpc-server and ngpmpc-robot as separate processes.
ngpmpc_add_test(NAME scan_test LABELS hil SERIAL SOURCES scan_test.cpp
  LIBS ngpmpc_recon_client nlohmann_json::nlohmann_json)
target_compile_definitions(scan_test PRIVATE
  NGPMPC_SERVER="$<TARGET_FILE:ngpmpc-server>"
  NGPMPC_BRIDGE="$<TARGET_FILE:ngpmpc-bridge>"
  NGPMPC_ROBOT="$<TARGET_FILE:ngpmpc-robot>")
add_dependencies(scan_test ngpmpc-server ngpmpc-bridge ngpmpc-robot)
if(NGPMPC_SANITIZE)
  target_compile_definitions(scan_test PRIVATE NGPMPC_HIL_PARTICLES=100)
else()
  target_compile_definitions(scan_test PRIVATE NGPMPC_HIL_PARTICLES=500)
endif()

# The main job with small settings: processes started, summary printed, all stopped after.
ngpmpc_add_test(NAME demo_test LABELS integration SERIAL TIMEOUT 1500 SOURCES demo_test.cpp
  LIBS ngpmpc_common)
target_compile_definitions(demo_test PRIVATE NGPMPC_CLI="$<TARGET_FILE:ngpmpc>")
# Under the sanitizers the controller is several times slower: fewer rollouts keep its step
# inside the 20 ms period (as in the hardware-in-loop tests).
if(NGPMPC_SANITIZE)
  target_compile_definitions(demo_test PRIVATE NGPMPC_DEMO_PARTICLES=100 NGPMPC_DEMO_REACH_STEPS=60)
else()
  target_compile_definitions(demo_test PRIVATE NGPMPC_DEMO_PARTICLES=500 NGPMPC_DEMO_REACH_STEPS=150)
endif()
add_dependencies(demo_test ngpmpc ngpmpc-server ngpmpc-bridge ngpmpc-robot)
