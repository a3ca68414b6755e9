add_executable(ngpmpc main.cpp render_command.cpp gt_esdf_command.cpp eval_esdf_command.cpp
                      demo_command.cpp fit_spheres_command.cpp eval_control_command.cpp
                      reconstruct_command.cpp board_views_command.cpp make_scene_command.cpp
                      eval_suite_command.cpp ablate_command.cpp colmap_command.cpp)
target_link_libraries(ngpmpc PRIVATE ngpmpc_sim ngpmpc_recon ngpmpc_model ngpmpc_robot ngpmpc_common TBB::tbb opencv_imgcodecs opencv_imgproc)
target_compile_definitions(ngpmpc PRIVATE NGPMPC_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  NGPMPC_SERVER_PATH="$<TARGET_FILE:ngpmpc-server>"
  NGPMPC_BRIDGE_PATH="$<TARGET_FILE:ngpmpc-bridge>"
  NGPMPC_ROBOT_PATH="$<TARGET_FILE:ngpmpc-robot>")
# The demo starts these three as separate processes.
add_dependencies(ngpmpc ngpmpc-server ngpmpc-bridge ngpmpc-robot)
if(TARGET CLI11::CLI11)
  target_link_libraries(ngpmpc PRIVATE CLI11::CLI11)
endif()
ngpmpc_target_defaults(ngpmpc)
