# Benchmark programs: run them by hand and record results in docs/BENCHMARKS.md.
foreach(name gt_esdf_bench render_bench mppi_bench ngp_trainer_bench ngp_threshold_sweep
             ngp_table1)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE ngpmpc_sim ngpmpc_server TBB::tbb)
  target_compile_definitions(${name} PRIVATE NGPMPC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  ngpmpc_target_defaults(${name})
endforeach()
