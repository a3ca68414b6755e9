# C++ code generated from the service contract, shared by the server and the client library.
set(gen_dir ${CMAKE_CURRENT_BINARY_DIR}/gen)
set(proto_file ${CMAKE_CURRENT_SOURCE_DIR}/reconstruction.proto)
find_program(NGPMPC_GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)
foreach(name reconstruction health reflection)
  add_custom_command(
    OUTPUT ${gen_dir}/${name}.pb.cc ${gen_dir}/${name}.pb.h ${gen_dir}/${name}.grpc.pb.cc
           ${gen_dir}/${name}.grpc.pb.h
    COMMAND ${CMAKE_COMMAND} -E make_directory ${gen_dir}
    COMMAND protobuf::protoc --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --cpp_out=${gen_dir}
            --grpc_out=${gen_dir} --plugin=protoc-gen-grpc=${NGPMPC_GRPC_CPP_PLUGIN}
            ${CMAKE_CURRENT_SOURCE_DIR}/${name}.proto
    DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${name}.proto
    COMMENT "protoc: ${name}.proto")
endforeach()

# Messages only (no gRPC runtime): what the frame validation and its fuzz target need.
add_library(ngpmpc_proto_messages STATIC ${gen_dir}/reconstruction.pb.cc)
target_include_directories(ngpmpc_proto_messages SYSTEM PUBLIC ${gen_dir})
target_link_libraries(ngpmpc_proto_messages PUBLIC protobuf::libprotobuf)

add_library(ngpmpc_proto STATIC ${gen_dir}/reconstruction.grpc.pb.cc ${gen_dir}/health.pb.cc
                               ${gen_dir}/health.grpc.pb.cc)
target_link_libraries(ngpmpc_proto PUBLIC ngpmpc_proto_messages gRPC::grpc++)
# The reflection protocol: the server implements it, the tests ask it.
add_library(ngpmpc_reflection_proto STATIC ${gen_dir}/reflection.pb.cc ${gen_dir}/reflection.grpc.pb.cc)
target_link_libraries(ngpmpc_reflection_proto PUBLIC ngpmpc_proto_messages gRPC::grpc++)
if(NGPMPC_SANITIZE)
  foreach(t ngpmpc_proto_messages ngpmpc_proto ngpmpc_reflection_proto)
    target_compile_options(${t} PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer)
  endforeach()
endif()
ngpmpc_layer(ngpmpc_proto_messages proto)
ngpmpc_layer(ngpmpc_reflection_proto proto)
ngpmpc_layer(ngpmpc_proto proto)
set(NGPMPC_PROTO_GEN_DIR ${gen_dir} PARENT_SCOPE)
set(NGPMPC_PROTO_FILE ${proto_file} PARENT_SCOPE)
