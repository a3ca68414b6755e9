#include "ngpmpc/robot/reconstruction_client.h"

#include <algorithm>
#include <chrono>
#include <cstring>
#include <fstream>
#include <map>
#include <thread>

#include "health.grpc.pb.h"
#include "ngpmpc/common/crc32.h"
#include "ngpmpc/common/transforms_json.h"

namespace ngpmpc::robot {

namespace fs = std::filesystem;

namespace {

std::string readFile(const std::string& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(std::string(what) + ": cannot read " + path);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

void check(const char* method, const grpc::Status& status) {
  if (!status.ok()) throw RpcError(method, status);
}

rpb::Vec3 vec(const Eigen::Vector3d& v) {
  rpb::Vec3 out;
  out.set_x(v.x());
  out.set_y(v.y());
  out.set_z(v.z());
  return out;
}

}  // namespace

std::string RpcError::codeName(grpc::StatusCode code) {
  static const char* const kNames[] = {"OK",
                                       "CANCELLED",
                                       "UNKNOWN",
                                       "INVALID_ARGUMENT",
                                       "DEADLINE_EXCEEDED",
                                       "NOT_FOUND",
                                       "ALREADY_EXISTS",
                                       "PERMISSION_DENIED",
                                       "RESOURCE_EXHAUSTED",
                                       "FAILED_PRECONDITION",
                                       "ABORTED",
                                       "OUT_OF_RANGE",
                                       "UNIMPLEMENTED",
                                       "INTERNAL",
                                       "UNAVAILABLE",
                                       "DATA_LOSS",
                                       "UNAUTHENTICATED"};
  const int c = int(code);
  return c >= 0 && c <= 16 ? kNames[c] : "code " + std::to_string(c);
}

std::shared_ptr<grpc::ChannelCredentials> channelCredentials(const ClientOptions& o) {
  if (o.tls_ca_file.empty()) {
    if (!o.tls_cert_file.empty())
      throw std::invalid_argument("tls: a client certificate needs --tls-ca");
    return grpc::InsecureChannelCredentials();
  }
  grpc::SslCredentialsOptions ssl;
  ssl.pem_root_certs = readFile(o.tls_ca_file, "tls CA");
  if (!o.tls_cert_file.empty()) {
    ssl.pem_cert_chain = readFile(o.tls_cert_file, "tls client certificate");
    ssl.pem_private_key = readFile(o.tls_key_file, "tls client key");
  }
  return grpc::SslCredentials(ssl);
}

ReconstructionClient::ReconstructionClient(const ClientOptions& options) : options_(options) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(16 << 20);
  if (!options_.tls_server_name.empty()) args.SetSslTargetNameOverride(options_.tls_server_name);
  channel_ = grpc::CreateCustomChannel(options_.target, channelCredentials(options_), args);
  stub_ = rpb::Reconstruction::NewStub(channel_);
}

ReconstructionClient::ReconstructionClient(std::shared_ptr<grpc::Channel> channel,
                                           const ClientOptions& options)
    : options_(options),
      channel_(std::move(channel)),
      stub_(rpb::Reconstruction::NewStub(channel_)) {}

void ReconstructionClient::prepare(grpc::ClientContext& context, double timeout_s) const {
  if (!options_.token.empty()) context.AddMetadata("authorization", "Bearer " + options_.token);
  if (timeout_s > 0)
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::microseconds(int64_t(timeout_s * 1e6)));
}

template <typename Request, typename Response>
Response ReconstructionClient::unary(const char* method,
                                     grpc::Status (rpb::Reconstruction::Stub::*call)(
                                         grpc::ClientContext*, const Request&, Response*),
                                     const Request& request) {
  grpc::ClientContext c;
  prepare(c, options_.call_timeout_s);
  Response response;
  check(method, (stub_.get()->*call)(&c, request, &response));
  return response;
}

void ReconstructionClient::waitUntilServing(double timeout_s) {
  auto health = grpc::health::v1::Health::NewStub(channel_);
  using Clock = std::chrono::steady_clock;
  const auto until = Clock::now() + std::chrono::microseconds(int64_t(timeout_s * 1e6));
  std::string last = "no answer";
  while (true) {
    const auto left = std::chrono::duration_cast<std::chrono::microseconds>(until - Clock::now());
    grpc::ClientContext c;
    c.set_deadline(
        std::chrono::system_clock::now() +
        std::clamp(left, std::chrono::microseconds(50000), std::chrono::microseconds(2000000)));
    c.set_wait_for_ready(true);
    grpc::health::v1::HealthCheckRequest request;
    request.set_service("ngpmpc.reconstruction.v1.Reconstruction");
    grpc::health::v1::HealthCheckResponse response;
    const grpc::Status status = health->Check(&c, request, &response);
    if (status.ok() && response.status() == grpc::health::v1::HealthCheckResponse::SERVING) return;
    last = status.ok()
               ? "status " +
                     grpc::health::v1::HealthCheckResponse::ServingStatus_Name(response.status())
               : RpcError::codeName(status.error_code()) + " " + status.error_message();
    if (Clock::now() >= until) {
      char text[64];
      std::snprintf(text, sizeof text, "%.1f", timeout_s);
      throw RpcError("Health.Check", grpc::Status(grpc::StatusCode::UNAVAILABLE,
                                                  options_.target + " not SERVING within " + text +
                                                      " s (last: " + last + ")"));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
}

rpb::Scan ReconstructionClient::createScan(const CameraIntrinsics& k,
                                           const Eigen::AlignedBox3d& workspace,
                                           const std::string& frame_id, const std::string& label,
                                           uint32_t expected_frames) {
  rpb::CreateScanRequest r;
  rpb::CameraIntrinsics* i = r.mutable_intrinsics();
  i->set_width(uint32_t(k.width));
  i->set_height(uint32_t(k.height));
  i->set_fx(k.fx);
  i->set_fy(k.fy);
  i->set_cx(k.cx);
  i->set_cy(k.cy);
  if (k.hasDistortion())
    for (double d : {k.k1, k.k2, k.p1, k.p2, k.k3}) i->add_distortion(d);
  *r.mutable_workspace()->mutable_min() = vec(workspace.min());
  *r.mutable_workspace()->mutable_max() = vec(workspace.max());
  r.set_frame_id(frame_id);
  r.set_label(label);
  r.set_expected_frames(expected_frames);
  return unary("CreateScan", &rpb::Reconstruction::Stub::CreateScan, r);
}

rpb::Scan ReconstructionClient::getScan(const std::string& scan_id) {
  rpb::GetScanRequest r;
  r.set_scan_id(scan_id);
  return unary("GetScan", &rpb::Reconstruction::Stub::GetScan, r);
}

std::vector<rpb::Scan> ReconstructionClient::listScans() {
  const rpb::ListScansResponse out =
      unary("ListScans", &rpb::Reconstruction::Stub::ListScans, rpb::ListScansRequest());
  std::vector<rpb::Scan> scans;
  for (const rpb::Scan& s : out.scans()) scans.push_back(s);
  return scans;
}

rpb::ServerInfo ReconstructionClient::serverInfo() {
  return unary("GetServerInfo", &rpb::Reconstruction::Stub::GetServerInfo,
               rpb::GetServerInfoRequest());
}

void ReconstructionClient::deleteScan(const std::string& scan_id) {
  rpb::DeleteScanRequest r;
  r.set_scan_id(scan_id);
  unary("DeleteScan", &rpb::Reconstruction::Stub::DeleteScan, r);
}

UploadProgress ReconstructionClient::upload(
    const std::string& scan_id, const std::vector<UploadFrame>& frames,
    const std::function<void(const rpb::FrameAck&)>& on_ack) {
  UploadProgress progress;
  std::map<uint32_t, uint32_t> stored;  // index -> crc on the server
  const rpb::Scan scan = getScan(scan_id);
  for (const rpb::StoredFrame& f : scan.frames()) stored[f.frame_index()] = f.crc32();
  std::vector<const UploadFrame*> to_send;
  for (const UploadFrame& f : frames) {
    auto it = stored.find(f.index);
    if (it != stored.end() && it->second == crc32Of(f.bytes))
      ++progress.skipped;
    else
      to_send.push_back(&f);
  }
  if (to_send.empty()) return progress;

  grpc::ClientContext c;
  prepare(c, options_.call_timeout_s + 0.05 * double(to_send.size()));
  auto stream = stub_->UploadFrames(&c);
  // Acknowledgements are read on their own thread so that the stream keeps flowing.
  std::thread reader([&] {
    rpb::FrameAck ack;
    while (stream->Read(&ack)) {
      (ack.result() == rpb::FrameAck::STORED ? progress.stored : progress.already_stored) += 1;
      if (on_ack) on_ack(ack);
    }
  });
  const size_t chunk = std::max<size_t>(options_.chunk_bytes, 1024);
  for (const UploadFrame* f : to_send) {
    rpb::UploadFramesRequest part;
    rpb::FrameHeader* h = part.mutable_header();
    h->set_scan_id(scan_id);
    h->set_frame_index(f->index);
    h->set_encoding(f->encoding);
    const Eigen::Matrix4d T = f->T_base_camera.matrix();
    for (int i = 0; i < 16; ++i) h->add_camera_to_base(T(i / 4, i % 4));
    h->set_timestamp_ns(f->timestamp_ns);
    h->set_size_bytes(f->bytes.size());
    bool ok = stream->Write(part);
    for (size_t at = 0; ok && at < f->bytes.size(); at += chunk) {
      rpb::UploadFramesRequest data;
      data.set_data(f->bytes.substr(at, chunk));
      ok = stream->Write(data);
    }
    if (!ok) break;  // the server ended the stream: its status says why
  }
  stream->WritesDone();
  reader.join();
  const grpc::Status status = stream->Finish();
  progress.next_index_position = progress.skipped + progress.stored + progress.already_stored;
  check("UploadFrames", status);
  if (progress.stored + progress.already_stored != to_send.size())
    throw RpcError("UploadFrames",
                   grpc::Status(grpc::StatusCode::DATA_LOSS,
                                std::to_string(to_send.size()) + " frames sent, " +
                                    std::to_string(progress.stored + progress.already_stored) +
                                    " acknowledged"));
  return progress;
}

UploadProgress ReconstructionClient::uploadWithRetry(
    const std::string& scan_id, const std::vector<UploadFrame>& frames, double retry_s,
    const std::function<void(const rpb::FrameAck&)>& on_ack) {
  const auto until =
      std::chrono::steady_clock::now() + std::chrono::microseconds(int64_t(retry_s * 1e6));
  UploadProgress total;
  while (true) {
    try {
      const UploadProgress p = upload(scan_id, frames, on_ack);
      total.stored += p.stored;
      total.already_stored += p.already_stored;
      total.skipped = p.skipped;
      total.next_index_position = uint32_t(frames.size());
      return total;
    } catch (const RpcError& e) {
      const bool transient = e.code() == grpc::StatusCode::UNAVAILABLE ||
                             e.code() == grpc::StatusCode::DEADLINE_EXCEEDED ||
                             e.code() == grpc::StatusCode::CANCELLED;
      if (!transient || std::chrono::steady_clock::now() > until) throw;
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
  }
}

rpb::Job ReconstructionClient::startReconstruction(const std::string& scan_id,
                                                   const rpb::JobOptions& options) {
  rpb::StartReconstructionRequest r;
  r.set_scan_id(scan_id);
  *r.mutable_options() = options;
  return unary("StartReconstruction", &rpb::Reconstruction::Stub::StartReconstruction, r);
}

rpb::Job ReconstructionClient::getJob(const std::string& job_id) {
  rpb::GetJobRequest r;
  r.set_job_id(job_id);
  return unary("GetJob", &rpb::Reconstruction::Stub::GetJob, r);
}

rpb::Job ReconstructionClient::cancelJob(const std::string& job_id) {
  rpb::CancelJobRequest r;
  r.set_job_id(job_id);
  return unary("CancelJob", &rpb::Reconstruction::Stub::CancelJob, r);
}

rpb::Job ReconstructionClient::watch(const std::string& job_id, double timeout_s,
                                     const std::function<void(const rpb::Job&)>& on_update,
                                     double update_interval_s) {
  rpb::WatchJobRequest r;
  r.set_job_id(job_id);
  r.set_update_interval_s(update_interval_s);
  grpc::ClientContext c;
  prepare(c, timeout_s);
  auto reader = stub_->WatchJob(&c, r);
  rpb::Job job, last;
  while (reader->Read(&job)) {
    if (on_update) on_update(job);
    last = job;
  }
  check("WatchJob", reader->Finish());
  return last;
}

DenseGrid ReconstructionClient::fetchEsdf(const std::string& job_id, uint32_t chunk_bytes) {
  rpb::GetResultRequest r;
  r.set_job_id(job_id);
  r.set_chunk_bytes(chunk_bytes);
  grpc::ClientContext c;
  prepare(c, options_.call_timeout_s);
  auto reader = stub_->GetEsdf(&c, r);
  rpb::EsdfChunk chunk;
  std::optional<rpb::GridHeader> header;
  DenseGrid grid;
  uint64_t received = 0;
  while (reader->Read(&chunk)) {
    if (chunk.has_header()) {
      header = chunk.header();
      GridSpec spec;
      spec.origin_m = {header->origin().x(), header->origin().y(), header->origin().z()};
      spec.voxel_size_m = {header->voxel_size().x(), header->voxel_size().y(),
                           header->voxel_size().z()};
      spec.dims = Eigen::Vector3i(int(header->nx()), int(header->ny()), int(header->nz()));
      if (const std::string e = spec.validate(); !e.empty())
        throw std::runtime_error("GetEsdf: bad grid header: " + e);
      grid = DenseGrid(spec);
    }
    if (!header) throw std::runtime_error("GetEsdf: data before the grid header");
    const uint64_t n = grid.values().size();
    if (chunk.data().size() % 4 != 0 || chunk.value_offset() != received ||
        chunk.value_offset() + chunk.data().size() / 4 > n)
      throw std::runtime_error("GetEsdf: chunk at value " + std::to_string(chunk.value_offset()) +
                               " out of order or past the grid");
    std::memcpy(grid.values().data() + chunk.value_offset(), chunk.data().data(),
                chunk.data().size());
    received += chunk.data().size() / 4;
  }
  check("GetEsdf", reader->Finish());
  if (!header) throw std::runtime_error("GetEsdf: no grid header received");
  if (received != grid.values().size())
    throw std::runtime_error("GetEsdf: " + std::to_string(received) + " of " +
                             std::to_string(grid.values().size()) + " values received");
  const uint32_t crc = crc32Of(std::string_view(reinterpret_cast<const char*>(grid.values().data()),
                                                grid.values().size() * 4));
  if (crc != header->crc32())
    throw std::runtime_error("GetEsdf: checksum mismatch (got " + std::to_string(crc) +
                             ", header says " + std::to_string(header->crc32()) + ")");
  return grid;
}

std::string ReconstructionClient::fetchFile(const char* method, const std::string& job_id) {
  rpb::GetResultRequest r;
  r.set_job_id(job_id);
  grpc::ClientContext c;
  prepare(c, options_.call_timeout_s);
  auto reader =
      std::string_view(method) == "GetMesh" ? stub_->GetMesh(&c, r) : stub_->GetEsdfVdb(&c, r);
  rpb::FileChunk chunk;
  std::string bytes;
  uint64_t total = 0;
  uint32_t crc = 0;
  bool first = true;
  while (reader->Read(&chunk)) {
    if (first) {
      total = chunk.total_bytes();
      crc = chunk.crc32();
      bytes.reserve(total);
      first = false;
    }
    if (chunk.offset() != bytes.size())
      throw std::runtime_error(std::string(method) + ": chunk out of order");
    bytes += chunk.data();
  }
  check(method, reader->Finish());
  if (bytes.size() != total || crc32Of(bytes) != crc)
    throw std::runtime_error(std::string(method) + ": size or checksum mismatch");
  return bytes;
}

std::string ReconstructionClient::fetchEsdfVdb(const std::string& job_id) {
  return fetchFile("GetEsdfVdb", job_id);
}
std::string ReconstructionClient::fetchMesh(const std::string& job_id) {
  return fetchFile("GetMesh", job_id);
}

std::vector<UploadFrame> ReconstructionClient::framesOfDataset(const fs::path& transforms_json,
                                                               CameraIntrinsics* intrinsics,
                                                               Eigen::AlignedBox3d* workspace) {
  const ScanDataset d = readTransformsJson(transforms_json);
  if (intrinsics) *intrinsics = d.intrinsics;
  if (workspace) {
    const nlohmann::json& w = d.extra.value("workspace", nlohmann::json());
    if (!w.is_object() || !w.contains("min") || !w.contains("max"))
      throw std::runtime_error(transforms_json.string() + ": no ngpmpc.workspace");
    *workspace =
        Eigen::AlignedBox3d(Eigen::Vector3d(w["min"][0].get<double>(), w["min"][1].get<double>(),
                                            w["min"][2].get<double>()),
                            Eigen::Vector3d(w["max"][0].get<double>(), w["max"][1].get<double>(),
                                            w["max"][2].get<double>()));
  }
  std::vector<UploadFrame> frames;
  for (size_t n = 0; n < d.frames.size(); ++n) {
    const ScanFrame& f = d.frames[n];
    UploadFrame u;
    u.index = uint32_t(n);
    const std::string ext = fs::path(f.file_path).extension().string();
    u.encoding = (ext == ".jpg" || ext == ".jpeg" || ext == ".JPG") ? rpb::JPEG : rpb::PNG;
    u.T_base_camera = f.T_base_camera;
    u.timestamp_ns = int64_t(n);
    u.bytes = readFile((transforms_json.parent_path() / f.file_path).string(), "frame");
    frames.push_back(std::move(u));
  }
  return frames;
}

}  // namespace ngpmpc::robot
