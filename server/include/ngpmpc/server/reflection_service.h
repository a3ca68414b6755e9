#pragma once
// gRPC server reflection (grpc.reflection.v1alpha) over the descriptors compiled into this
// binary, behind the same bearer-token check as the Reconstruction service: a caller without a
// valid token learns nothing about the API.

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "reflection.grpc.pb.h"

namespace ngpmpc::server {

class ReflectionService final : public grpc::reflection::v1alpha::ServerReflection::Service {
 public:
  /// `services`: the full names listed; `authorize`: OK, or the status a refused caller gets.
  ReflectionService(std::vector<std::string> services,
                    std::function<grpc::Status(const grpc::ServerContext&)> authorize);

  grpc::Status ServerReflectionInfo(
      grpc::ServerContext* context,
      grpc::ServerReaderWriter<grpc::reflection::v1alpha::ServerReflectionResponse,
                               grpc::reflection::v1alpha::ServerReflectionRequest>* stream)
      override;

  /// One request's answer (`sent`: files already sent on this stream, which are not repeated).
  grpc::reflection::v1alpha::ServerReflectionResponse answer(
      const grpc::reflection::v1alpha::ServerReflectionRequest& request,
      std::vector<std::string>& sent) const;

 private:
  std::vector<std::string> services_;
  std::function<grpc::Status(const grpc::ServerContext&)> authorize_;
};

}  // namespace ngpmpc::server
