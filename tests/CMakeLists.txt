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

# The real-scan path with nothing from the arm (tests/real_scan_test.cpp): a board scene
# rendered, posed by COLMAP in the board's frame, reconstructed and scored against the paper's
# row. About 15 minutes on 2 cores, so not part of the default suite: `make real-scan-check` runs
# it, and -DNGPMPC_REAL_SCAN_TEST=ON registers it with ctest (label realscan).
add_executable(real_scan_test real_scan_test.cpp)
target_link_libraries(real_scan_test PRIVATE ngpmpc_sim nlohmann_json::nlohmann_json GTest::gtest
                                             GTest::gtest_main)
ngpmpc_target_defaults(real_scan_test)
target_compile_definitions(real_scan_test PRIVATE NGPMPC_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                                  NGPMPC_CLI="$<TARGET_FILE:ngpmpc>")
add_dependencies(real_scan_test ngpmpc)
option(NGPMPC_REAL_SCAN_TEST "Register the 15-minute real-scan test with ctest" OFF)
if(NGPMPC_REAL_SCAN_TEST)
  add_test(NAME RealScan.BoardScenePosedByColmapIsWithinThePapersRow COMMAND real_scan_test)
  set_tests_properties(RealScan.BoardScenePosedByColmapIsWithinThePapersRow PROPERTIES
    LABELS realscan TIMEOUT 5400 RUN_SERIAL TRUE)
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

# libFuzzer targets for every reader of outside input, built with clang (GCC has no libFuzzer)
# under AddressSanitizer and UndefinedBehaviorSanitizer from the same sources as the product, and
# run for a bounded time over their committed seeds in the sanitizer suite (make test-sanitize;
# there ctest -L fuzz runs them alone; the Release suite does not build them again):
#   frame_fuzzer        an uploaded frame (header and image) through the server's checks
#   scene_fuzzer        the scene reader (ngpmpc-scene/1 JSON)
#   transforms_fuzzer   the transforms.json reader
#   can_bridge_fuzzer   CAN frames through the codec, the E2E checks and the bridge
#   robot_model_fuzzer  the URDF and sphere/limit YAML loader
find_program(NGPMPC_CLANGXX NAMES clang++ clang++-14)
# ngpmpc_add_fuzzer(NAME SECONDS SEEDS DIR SOURCES ... [INCLUDES ...] [FLAGS ...] [LIBS ...])
function(ngpmpc_add_fuzzer name)
  cmake_parse_arguments(F "" "SECONDS;SEEDS" "SOURCES;INCLUDES;FLAGS;LIBS" ${ARGN})
  set(fuzzer ${CMAKE_CURRENT_BINARY_DIR}/fuzz/${name})
  set(includes)
  foreach(dir ${F_INCLUDES})
    list(APPEND includes -I${dir})
  endforeach()
  add_custom_command(
    OUTPUT ${fuzzer}
    COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_CURRENT_BINARY_DIR}/fuzz
    COMMAND ${NGPMPC_CLANGXX} -std=c++20 -g -O1 -fsanitize=fuzzer,address,undefined
            -fno-sanitize-recover=undefined -Wall -Wextra -Werror ${includes}
            -isystem /usr/include/eigen3 -isystem /usr/include/opencv4 ${F_FLAGS} ${F_SOURCES}
            -o ${fuzzer} ${F_LIBS} -lpthread
    DEPENDS ${F_SOURCES}
    COMMENT "clang++ -fsanitize=fuzzer: ${name}"
    VERBATIM)
  add_custom_target(${name} ALL DEPENDS ${fuzzer})
  string(REGEX REPLACE "_fuzzer$" "" short ${name})
  add_test(NAME Fuzz.${short}
           COMMAND ${CMAKE_COMMAND} -E env ASAN_OPTIONS=detect_leaks=0 UBSAN_OPTIONS=halt_on_error=1
                   ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/run_fuzzer.sh ${fuzzer}
                   ${CMAKE_CURRENT_BINARY_DIR}/fuzz_corpus_${short} ${F_SEEDS} ${F_SECONDS})
  set_tests_properties(Fuzz.${short} PROPERTIES LABELS fuzz TIMEOUT 300)
endfunction()
if(NGPMPC_CLANGXX AND NGPMPC_SANITIZE)
  set(src ${PROJECT_SOURCE_DIR})
  set(fuzz_dir ${CMAKE_CURRENT_SOURCE_DIR}/fuzz)
  ngpmpc_add_fuzzer(frame_fuzzer SECONDS 20 SEEDS ${fuzz_dir}/corpus
    SOURCES ${fuzz_dir}/frame_fuzzer.cpp ${src}/server/src/frame_validation.cpp
            ${src}/common/src/camera.cpp ${NGPMPC_PROTO_GEN_DIR}/reconstruction.pb.cc
    INCLUDES ${src}/server/include ${src}/common/include
    FLAGS -isystem ${NGPMPC_PROTO_GEN_DIR}
    LIBS -lprotobuf -lopencv_imgcodecs -lopencv_core -lz)
  ngpmpc_add_fuzzer(scene_fuzzer SECONDS 10 SEEDS ${fuzz_dir}/seeds/scene
    SOURCES ${fuzz_dir}/scene_fuzzer.cpp ${src}/sim/src/scene.cpp ${src}/sim/src/shapes.cpp
            ${src}/sim/src/mesh_shape.cpp ${src}/sim/src/profile.cpp ${src}/sim/src/texture.cpp
            ${src}/sim/src/winding_number.cpp
            ${src}/common/src/mesh_index.cpp ${src}/common/src/embree_device.cpp
            ${src}/common/src/triangle_mesh.cpp
    INCLUDES ${src}/sim/include ${src}/common/include
    LIBS -lembree3 -lassimp)
  ngpmpc_add_fuzzer(transforms_fuzzer SECONDS 10 SEEDS ${fuzz_dir}/seeds/transforms
    SOURCES ${fuzz_dir}/transforms_fuzzer.cpp ${src}/common/src/transforms_json.cpp
            ${src}/common/src/camera.cpp ${src}/common/src/image_header.cpp
    INCLUDES ${src}/common/include)
  ngpmpc_add_fuzzer(colmap_fuzzer SECONDS 10 SEEDS ${fuzz_dir}/seeds/colmap
    SOURCES ${fuzz_dir}/colmap_fuzzer.cpp ${src}/common/src/colmap_model.cpp
            ${src}/common/src/transforms_json.cpp ${src}/common/src/camera.cpp
            ${src}/common/src/image_header.cpp
    INCLUDES ${src}/common/include)
  ngpmpc_add_fuzzer(can_bridge_fuzzer SECONDS 10 SEEDS ${fuzz_dir}/seeds/can_bridge
    SOURCES ${fuzz_dir}/can_bridge_fuzzer.cpp ${src}/firmware_bridge/src/bridge.cpp
            ${src}/firmware_bridge/src/joint_drive.cpp ${src}/firmware_bridge/src/joint_bus.cpp
            ${src}/firmware_bridge/src/e2e.cpp ${src}/firmware_bridge/src/can_transport.cpp
            ${src}/firmware_bridge/src/mock_bus.cpp ${src}/firmware_bridge/src/socketcan.cpp
            ${src}/common/src/clock.cpp
    INCLUDES ${src}/firmware_bridge/include ${src}/common/include)
  ngpmpc_add_fuzzer(robot_model_fuzzer SECONDS 10 SEEDS ${fuzz_dir}/seeds/robot_model
    SOURCES ${fuzz_dir}/robot_model_fuzzer.cpp ${src}/model/src/robot_model.cpp
    INCLUDES ${src}/model/include ${src}/common/include
    FLAGS -DNGPMPC_ROBOTS_DIR=\"${src}/model/robots\"
    LIBS -lurdfdom_model -lyaml-cpp)
elseif(NGPMPC_SANITIZE)
  message(WARNING "clang++ not found: the fuzz targets are not built")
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
  target_compile_definitions(scan_test PRIVATE NGPMPC_HIL_PARTICLES=100 NGPMPC_HIL_TIMING_CHECKS=0)
else()
  target_compile_definitions(scan_test PRIVATE NGPMPC_HIL_PARTICLES=500 NGPMPC_HIL_TIMING_CHECKS=1)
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
