add_executable(ngpmpc main.cpp render_command.cpp gt_esdf_command.cpp eval_esdf_command.cpp
                      demo_command.cpp fit_spheres_command.cpp eval_control_command.cpp
                      reconstruct_command.cpp)
target_link_libraries(ngpmpc PRIVATE ngpmpc_sim ngpmpc_server ngpmpc_common TBB::tbb opencv_imgcodecs opencv_imgproc)
target_compile_definitions(ngpmpc PRIVATE NGPMPC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
if(TARGET CLI11::CLI11)
  target_link_libraries(ngpmpc PRIVATE CLI11::CLI11)
endif()
ngpmpc_target_defaults(ngpmpc)
