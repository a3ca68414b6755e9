#include "ngpmpc/server/reflection_service.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/descriptor.pb.h>

#include <algorithm>

namespace ngpmpc::server {

namespace rpb = grpc::reflection::v1alpha;
namespace gp = google::protobuf;

namespace {

void error(rpb::ServerReflectionResponse& response, grpc::StatusCode code,
           const std::string& message) {
  response.mutable_error_response()->set_error_code(int(code));
  response.mutable_error_response()->set_error_message(message);
}

// The file and, depth first, every file it imports that this stream has not yet been sent.
void addFile(const gp::FileDescriptor* file, std::vector<std::string>& sent,
             rpb::FileDescriptorResponse& out) {
  if (std::find(sent.begin(), sent.end(), file->name()) != sent.end()) return;
  sent.push_back(file->name());
  gp::FileDescriptorProto proto;
  file->CopyTo(&proto);
  out.add_file_descriptor_proto(proto.SerializeAsString());
  for (int i = 0; i < file->dependency_count(); ++i) addFile(file->dependency(i), sent, out);
}

}  // namespace

ReflectionService::ReflectionService(
    std::vector<std::string> services,
    std::function<grpc::Status(const grpc::ServerContext&)> authorize)
    : services_(std::move(services)), authorize_(std::move(authorize)) {}

rpb::ServerReflectionResponse ReflectionService::answer(const rpb::ServerReflectionRequest& r,
                                                        std::vector<std::string>& sent) const {
  const gp::DescriptorPool* pool = gp::DescriptorPool::generated_pool();
  rpb::ServerReflectionResponse response;
  response.set_valid_host(r.host());
  *response.mutable_original_request() = r;
  const auto file_response = [&](const gp::FileDescriptor* file, const std::string& what) {
    if (!file) return error(response, grpc::StatusCode::NOT_FOUND, what + " is not known");
    addFile(file, sent, *response.mutable_file_descriptor_response());
  };
  switch (r.message_request_case()) {
    case rpb::ServerReflectionRequest::kListServices:
      for (const std::string& name : services_)
        response.mutable_list_services_response()->add_service()->set_name(name);
      break;
    case rpb::ServerReflectionRequest::kFileByFilename:
      file_response(pool->FindFileByName(r.file_by_filename()),
                    "file_by_filename: '" + r.file_by_filename() + "'");
      break;
    case rpb::ServerReflectionRequest::kFileContainingSymbol:
      file_response(pool->FindFileContainingSymbol(r.file_containing_symbol()),
                    "file_containing_symbol: '" + r.file_containing_symbol() + "'");
      break;
    case rpb::ServerReflectionRequest::kFileContainingExtension: {
      const rpb::ExtensionRequest& e = r.file_containing_extension();
      const gp::Descriptor* type = pool->FindMessageTypeByName(e.containing_type());
      const gp::FieldDescriptor* field =
          type ? pool->FindExtensionByNumber(type, e.extension_number()) : nullptr;
      file_response(field ? field->file() : nullptr,
                    "file_containing_extension: " + std::to_string(e.extension_number()) + " of '" +
                        e.containing_type() + "'");
      break;
    }
    case rpb::ServerReflectionRequest::kAllExtensionNumbersOfType: {
      const gp::Descriptor* type = pool->FindMessageTypeByName(r.all_extension_numbers_of_type());
      if (!type) {
        error(response, grpc::StatusCode::NOT_FOUND,
              "all_extension_numbers_of_type: '" + r.all_extension_numbers_of_type() +
                  "' is not known");
        break;
      }
      std::vector<const gp::FieldDescriptor*> extensions;
      pool->FindAllExtensions(type, &extensions);
      rpb::ExtensionNumberResponse* out = response.mutable_all_extension_numbers_response();
      out->set_base_type_name(type->full_name());
      for (const gp::FieldDescriptor* f : extensions) out->add_extension_number(f->number());
      break;
    }
    default:
      error(response, grpc::StatusCode::INVALID_ARGUMENT,
            "message_request: none of list_services, file_by_filename, file_containing_symbol, "
            "file_containing_extension, all_extension_numbers_of_type");
  }
  return response;
}

grpc::Status ReflectionService::ServerReflectionInfo(
    grpc::ServerContext* context,
    grpc::ServerReaderWriter<rpb::ServerReflectionResponse, rpb::ServerReflectionRequest>* stream) {
  if (grpc::Status status = authorize_(*context); !status.ok()) return status;
  std::vector<std::string> sent;
  rpb::ServerReflectionRequest request;
  while (stream->Read(&request))
    if (!stream->Write(answer(request, sent))) break;
  return grpc::Status::OK;
}

}  // namespace ngpmpc::server
