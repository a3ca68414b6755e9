# Tests that cross components: the ngpmpc command line end to end.
ngpmpc_add_test(NAME cli_test LABELS integration SOURCES cli_test.cpp
  LIBS ngpmpc_common nlohmann_json::nlohmann_json)
target_compile_definitions(cli_test PRIVATE NGPMPC_CLI="$<TARGET_FILE:ngpmpc>")
add_dependencies(cli_test ngpmpc)
