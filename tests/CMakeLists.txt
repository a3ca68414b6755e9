# Tests that cross components: the ngpmpc command line end to end.
ngpmpc_add_test(NAME cli_test LABELS integration SOURCES cli_test.cpp
  LIBS ngpmpc_common nlohmann_json::nlohmann_json)
target_compile_definitions(cli_test PRIVATE NGPMPC_CLI="$<TARGET_FILE:ngpmpc>")
add_dependencies(cli_test ngpmpc)

# Hardware-in-loop on the mock bus: ngpmpc-robot and ngpmpc-bridge as separate processes.
ngpmpc_add_test(NAME hil_test LABELS hil SOURCES hil_test.cpp
  LIBS ngpmpc_sim ngpmpc_bus nlohmann_json::nlohmann_json)
target_compile_definitions(hil_test PRIVATE
  NGPMPC_CLI="$<TARGET_FILE:ngpmpc>"
  NGPMPC_BRIDGE="$<TARGET_FILE:ngpmpc-bridge>"
  NGPMPC_ROBOT="$<TARGET_FILE:ngpmpc-robot>")
add_dependencies(hil_test ngpmpc ngpmpc-bridge ngpmpc-robot)
# Under the sanitizers the controller runs several times slower: fewer rollouts keep its step
# inside the 20 ms period, in the reference run and over the bus alike.
if(NGPMPC_SANITIZE)
  target_compile_definitions(hil_test PRIVATE NGPMPC_HIL_PARTICLES=100)
else()
  target_compile_definitions(hil_test PRIVATE NGPMPC_HIL_PARTICLES=500)
endif()
# The cases share the machine's cores with their three processes: never beside other tests.
set_tests_properties(${hil_test_TESTS} PROPERTIES RUN_SERIAL TRUE)
