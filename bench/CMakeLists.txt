# Benchmark programs: run them by hand and record results in docs/BENCHMARKS.md.
foreach(name gt_esdf_bench render_bench mppi_bench ngp_trainer_bench ngp_threshold_sweep
             ngp_table1 roofline_bench depth_maps_bench)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE ngpmpc_sim ngpmpc_recon TBB::tbb)
  target_compile_definitions(${name} PRIVATE NGPMPC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  ngpmpc_target_defaults(${name})
endforeach()

add_executable(joint_bus_soak joint_bus_soak.cpp)
target_link_libraries(joint_bus_soak PRIVATE ngpmpc_robot ngpmpc_bus nlohmann_json::nlohmann_json)
target_compile_definitions(joint_bus_soak PRIVATE NGPMPC_BRIDGE="$<TARGET_FILE:ngpmpc-bridge>")
add_dependencies(joint_bus_soak ngpmpc-bridge)
ngpmpc_target_defaults(joint_bus_soak)

add_executable(service_bench service_bench.cpp)
target_link_libraries(service_bench PRIVATE ngpmpc_recon_client opencv_core opencv_imgcodecs
                                            opencv_imgproc)
target_compile_definitions(service_bench PRIVATE NGPMPC_SERVER="$<TARGET_FILE:ngpmpc-server>"
  NGPMPC_CLI="$<TARGET_FILE:ngpmpc>" NGPMPC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(service_bench ngpmpc-server ngpmpc)
ngpmpc_target_defaults(service_bench)
