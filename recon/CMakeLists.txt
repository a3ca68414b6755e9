# The reconstruction library: the NGP radiance field and its CPU trainer, and the extraction of
# mesh and ESDF from it. No service, no network: `ngpmpc reconstruct` and the server both call it.
add_library(ngpmpc_recon STATIC
  src/ngp_model.cpp
  src/mlp_gemm.cpp
  src/mlp_gemm.h
  src/trainer_config.cpp
  src/cpu/cpu_trainer.cpp
  src/cpu/cpu_trainer.h
  src/cpu/passes.cpp
  src/cpu/queries.cpp
  src/cpu/environment_map.h
  src/cpu/frame_corrections.cpp
  src/cpu/kernels.h
  src/cpu/occupancy_grid.cpp
  src/cpu/ray_batch.cpp
  src/training_data.cpp
  src/extraction.cpp
  src/extraction/depth_maps.cpp
  src/extraction/esdf.cpp
  src/extraction/floaters.cpp
  src/extraction/haze.cpp
  src/extraction/roof_fill.cpp
  src/extraction/specks.cpp
  src/extraction/stages.h
  src/extraction/table_plane.cpp
  src/extraction/visibility.cpp
  src/extraction/workspace_floor.cpp
  src/extraction_options.cpp
  src/reconstruct.cpp)
# src/: the CPU backend's own headers (cpu/), for its sources and the recon tests only.
target_include_directories(ngpmpc_recon PUBLIC include PRIVATE src)
target_link_libraries(ngpmpc_recon
  PUBLIC ngpmpc_common Eigen3::Eigen nlohmann_json::nlohmann_json opencv_core
  PRIVATE TBB::tbb OpenVDB::openvdb opencv_imgcodecs opencv_imgproc)
ngpmpc_target_defaults(ngpmpc_recon)
# No code here reads errno after a math function, and with errno set by std::sqrt the trainer's
# per-entry loops (sparse Adam) stay scalar: with this flag they compile to vector square roots.
target_compile_options(ngpmpc_recon PRIVATE -fno-math-errno)
ngpmpc_layer(ngpmpc_recon recon)

if(NGPMPC_BUILD_TESTS)
  ngpmpc_add_test(NAME recon_test LABELS unit
    SOURCES test/ngp_model_test.cpp test/extraction_test.cpp test/extraction_options_test.cpp
            test/cpu_components_test.cpp
    LIBS ngpmpc_recon ngpmpc_sim TBB::tbb)
  target_include_directories(recon_test PRIVATE src)
  # Trains on a rendered sphere (2000 steps, about 2 minutes in Release) and measures the radius
  # it recovers: the acceptance check of the reconstruction issue. Not in the sanitizer build:
  # there the training ran at 69 k samples/s (270 k in Release) and showed an ETA of 23 minutes;
  # the trainer's code runs under the sanitizers in recon_test (gradient checks, determinism,
  # sparsity, bad datasets).
  if(NOT NGPMPC_SANITIZE)
    ngpmpc_add_test(NAME recon_reconstruction_check LABELS slow
      SOURCES test/reconstruction_test.cpp
      LIBS ngpmpc_recon ngpmpc_sim TBB::tbb)
  endif()
endif()
