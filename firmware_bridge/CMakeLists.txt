# The joint bus (codec, E2E, transports) is shared by the robot client and the bridge; the
# bridge library holds the drive state machines and the simulated drives.
add_library(ngpmpc_bus STATIC
  src/can_transport.cpp
  src/e2e.cpp
  src/joint_bus.cpp
  src/mock_bus.cpp
  src/socketcan.cpp)
target_include_directories(ngpmpc_bus PUBLIC include)
target_link_libraries(ngpmpc_bus PUBLIC ngpmpc_common)
ngpmpc_target_defaults(ngpmpc_bus)
ngpmpc_layer(ngpmpc_bus bus)

add_library(ngpmpc_bridge STATIC src/bridge.cpp src/joint_drive.cpp)
target_include_directories(ngpmpc_bridge PUBLIC include)
target_link_libraries(ngpmpc_bridge PUBLIC ngpmpc_bus ngpmpc_common Eigen3::Eigen)
ngpmpc_target_defaults(ngpmpc_bridge)
ngpmpc_layer(ngpmpc_bridge bridge)

add_executable(ngpmpc-bridge app/bridge_main.cpp)
target_link_libraries(ngpmpc-bridge PRIVATE ngpmpc_bridge ngpmpc_model ngpmpc_common spdlog::spdlog
                                            nlohmann_json::nlohmann_json)
if(TARGET CLI11::CLI11)
  target_link_libraries(ngpmpc-bridge PRIVATE CLI11::CLI11)
endif()
ngpmpc_target_defaults(ngpmpc-bridge)

if(NGPMPC_BUILD_TESTS)
  ngpmpc_add_test(NAME bus_test LABELS unit
    SOURCES test/e2e_test.cpp test/dbc_test.cpp test/mock_bus_test.cpp test/joint_drive_test.cpp
            test/bridge_test.cpp test/socketcan_test.cpp
    LIBS ngpmpc_bridge)
  target_compile_definitions(bus_test PRIVATE NGPMPC_DBC="${PROJECT_SOURCE_DIR}/proto/joint_bus.dbc"
    NGPMPC_DBC_DUMP="${CMAKE_CURRENT_SOURCE_DIR}/test/dbc_dump.py")
endif()
