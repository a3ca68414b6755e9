#pragma once
// The C++ client of the reconstruction server (proto/reconstruction.proto): create a scan,
// upload frames with resume after a lost connection or a server restart, run a job, watch it,
// and fetch the ESDF (checksum verified) and the mesh.

#include <grpcpp/grpcpp.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/common/dense_grid.h"
#include "reconstruction.grpc.pb.h"

namespace ngpmpc::robot {

namespace rpb = ::ngpmpc::reconstruction::v1;

/// A failed call: the gRPC status and the server's message.
class RpcError : public std::runtime_error {
 public:
  RpcError(const char* method, const grpc::Status& status)
      : std::runtime_error(std::string(method) + ": " + codeName(status.error_code()) + ": " +
                           status.error_message()),
        code_(status.error_code()),
        message_(status.error_message()) {}
  grpc::StatusCode code() const { return code_; }
  const std::string& serverMessage() const { return message_; }
  static std::string codeName(grpc::StatusCode code);

 private:
  grpc::StatusCode code_;
  std::string message_;
};

struct ClientOptions {
  std::string target = "127.0.0.1:50051";
  std::string token;  ///< bearer token; empty: none sent
  /// TLS when ca_file is set (the server's CA); mutual TLS with cert_file and key_file too.
  std::string tls_ca_file, tls_cert_file, tls_key_file;
  std::string tls_server_name;   ///< overrides the name checked against the certificate
  double call_timeout_s = 60;    ///< deadline of unary calls and of each upload stream
  size_t chunk_bytes = 1 << 20;  ///< data part size of an upload
};

/// One frame to upload: encoded image bytes and where the camera was.
struct UploadFrame {
  uint32_t index = 0;
  rpb::ImageEncoding encoding = rpb::PNG;
  Eigen::Isometry3d T_base_camera = Eigen::Isometry3d::Identity();  ///< OpenCV camera axes
  int64_t timestamp_ns = 0;
  std::string bytes;
};

struct UploadProgress {
  uint32_t stored = 0, already_stored = 0;  ///< acknowledged in this call
  uint32_t skipped = 0;                     ///< already on the server before this call (by GetScan)
  uint32_t next_index_position = 0;         ///< frames[0..this) are acknowledged
};

class ReconstructionClient {
 public:
  explicit ReconstructionClient(const ClientOptions& options);
  /// For tests: talk over a given channel.
  ReconstructionClient(std::shared_ptr<grpc::Channel> channel, const ClientOptions& options);

  /// Waits until the server's health check says SERVING, or throws after timeout_s.
  void waitUntilServing(double timeout_s);

  rpb::Scan createScan(const CameraIntrinsics& intrinsics, const Eigen::AlignedBox3d& workspace,
                       const std::string& frame_id = "base", const std::string& label = "",
                       uint32_t expected_frames = 0);
  rpb::Scan getScan(const std::string& scan_id);
  std::vector<rpb::Scan> listScans();
  void deleteScan(const std::string& scan_id);
  /// The server's version, security (with its exposure warnings), limits and store use.
  rpb::ServerInfo serverInfo();

  /// Sends frames[from..] in one stream; every acknowledgement calls on_ack. Frames that
  /// GetScan lists with the same CRC are skipped. Throws RpcError on the first refusal or when
  /// the connection drops; `progress` then tells how far it got, and calling again resumes.
  UploadProgress upload(const std::string& scan_id, const std::vector<UploadFrame>& frames,
                        const std::function<void(const rpb::FrameAck&)>& on_ack = nullptr);
  /// upload() retried on UNAVAILABLE (server restarting) for up to retry_s seconds.
  UploadProgress uploadWithRetry(const std::string& scan_id, const std::vector<UploadFrame>& frames,
                                 double retry_s,
                                 const std::function<void(const rpb::FrameAck&)>& on_ack = nullptr);

  rpb::Job startReconstruction(const std::string& scan_id, const rpb::JobOptions& options);
  rpb::Job getJob(const std::string& job_id);
  rpb::Job cancelJob(const std::string& job_id);
  /// Follows the job until it ends (or timeout_s passes: DEADLINE_EXCEEDED); returns the last
  /// state seen. on_update sees every update.
  rpb::Job watch(const std::string& job_id, double timeout_s,
                 const std::function<void(const rpb::Job&)>& on_update = nullptr,
                 double update_interval_s = 0.5);

  /// The ESDF of a SUCCEEDED job; throws std::runtime_error when the checksum or the size does
  /// not hold.
  DenseGrid fetchEsdf(const std::string& job_id, uint32_t chunk_bytes = 0);
  /// esdf.vdb or mesh.ply of a SUCCEEDED job, checksum verified.
  std::string fetchEsdfVdb(const std::string& job_id);
  std::string fetchMesh(const std::string& job_id);

  /// The frames of a transforms.json dataset, encoded bytes as stored on disk.
  static std::vector<UploadFrame> framesOfDataset(const std::filesystem::path& transforms_json,
                                                  CameraIntrinsics* intrinsics,
                                                  Eigen::AlignedBox3d* workspace);

 private:
  void prepare(grpc::ClientContext& context, double timeout_s) const;
  /// One unary call with the token and the call deadline; throws RpcError when it fails.
  template <typename Request, typename Response>
  Response unary(const char* method,
                 grpc::Status (rpb::Reconstruction::Stub::*call)(grpc::ClientContext*,
                                                                 const Request&, Response*),
                 const Request& request);
  std::string fetchFile(const char* method, const std::string& job_id);

  ClientOptions options_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<rpb::Reconstruction::Stub> stub_;
};

/// The channel credentials of a set of options (TLS, mutual TLS or insecure).
std::shared_ptr<grpc::ChannelCredentials> channelCredentials(const ClientOptions& options);

}  // namespace ngpmpc::robot
