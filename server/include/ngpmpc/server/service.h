#pragma once
// The gRPC face of the server: the Reconstruction service of proto/reconstruction.proto over a
// FrameStore and a JobScheduler, plus grpc.health.v1 and (optionally) reflection.

#include <grpcpp/grpcpp.h>

#include <memory>
#include <string>
#include <vector>

#include "ngpmpc/server/frame_store.h"
#include "ngpmpc/server/job_scheduler.h"
#include "reconstruction.grpc.pb.h"

namespace ngpmpc::server {

struct ServerConfig {
  std::filesystem::path data_dir;
  std::string listen = "127.0.0.1:50051";  ///< host:port; port 0 picks a free one
  FrameLimits limits;
  SchedulerOptions scheduler;
  /// Largest gRPC message accepted (frames travel in data parts of at most this size).
  int max_message_bytes = 8 << 20;
  // Security: TLS when cert and key are set; mutual TLS when client_ca is set too.
  std::string tls_cert_file, tls_key_file, tls_client_ca_file;
  /// Accepted bearer tokens; empty: no token check.
  std::vector<std::string> tokens;
  /// Serve a non-loopback address without TLS and a token (refused at start otherwise).
  bool insecure = false;
  bool reflection = false;       ///< grpc.reflection.v1alpha, behind the token like every method
  double shutdown_grace_s = 30;  ///< running jobs get this long to finish on SIGTERM
  /// Streaming calls (uploads, watches, downloads) served at once; more: RESOURCE_EXHAUSTED.
  int max_streams = 32;
  /// An upload stream that sends nothing for this long is closed (what it stored stays).
  double stream_idle_s = 120;
  std::string validate() const;
  /// What an operator should know about how this server is exposed (an --insecure listen:
  /// plaintext, no token); empty when it is reachable only from this machine or fully secured.
  /// Logged at start and served by GetServerInfo.
  std::vector<std::string> exposureWarnings() const;
};

/// "authorization: Bearer <token>": the SHA-256 digest of the sent token compared in constant
/// time with the digest of every accepted token (neither the token's length nor which token
/// matched shows in the time taken).
grpc::Status checkBearerToken(const grpc::ServerContext& context,
                              const std::vector<std::string>& tokens);

/// True for an address only this machine can reach: 127.0.0.0/8, ::1, localhost, unix sockets.
bool isLoopbackAddress(const std::string& listen);

class ReconstructionServer {
 public:
  /// Opens the store (recovering it), starts the scheduler and listens; throws with the reason
  /// when the address cannot be bound or a file cannot be read.
  explicit ReconstructionServer(const ServerConfig& config);
  ~ReconstructionServer();
  int port() const { return port_; }
  const FrameStore& store() const { return *store_; }
  /// Health NOT_SERVING, no new calls, running jobs finish within the grace period or are
  /// queued again, then the listener closes. Idempotent.
  void shutdown();
  void wait();

 private:
  class Service;
  ServerConfig config_;
  std::unique_ptr<FrameStore> store_;
  std::unique_ptr<JobScheduler> scheduler_;
  std::unique_ptr<Service> service_;
  std::unique_ptr<grpc::Service> reflection_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
  bool shut_down_ = false;
};

/// The service name under which health is reported.
inline constexpr const char* kServiceName = "ngpmpc.reconstruction.v1.Reconstruction";

}  // namespace ngpmpc::server
