#include "ngpmpc/server/service.h"

#include <arpa/inet.h>
#include <grpcpp/health_check_service_interface.h>
#include <openssl/crypto.h>
#include <openssl/sha.h>

#include <spdlog/spdlog.h>
#include <array>
#include <atomic>
#include <bit>
#include <condition_variable>
#include <fstream>
#include <map>
#include <optional>
#include <sstream>
#include <thread>

#include "ngpmpc/common/dense_grid.h"
#include "ngpmpc/server/reflection_service.h"

namespace ngpmpc::server {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

static_assert(std::endian::native == std::endian::little,
              "the wire ESDF is little-endian float32 and is sent from memory as it is");

grpc::Status toStatus(const ServiceError& e) {
  return grpc::Status(grpc::StatusCode(int(e.code())), e.what());
}

using Digest = std::array<unsigned char, SHA256_DIGEST_LENGTH>;
Digest sha256(std::string_view text) {
  Digest d{};
  SHA256(reinterpret_cast<const unsigned char*>(text.data()), text.size(), d.data());
  return d;
}

std::string peerOf(const grpc::ServerContext& context) { return context.peer(); }

bool terminal(pb::JobState s) {
  return s == pb::JOB_SUCCEEDED || s == pb::JOB_FAILED || s == pb::JOB_CANCELLED;
}

uint32_t chunkBytes(uint32_t requested) {
  if (requested == 0) return 1u << 20;
  if (requested > (4u << 20))
    throw ServiceError(Code::kInvalidArgument,
                       "chunk_bytes: " + std::to_string(requested) + " exceeds 4194304");
  return std::max<uint32_t>(4, requested & ~3u);
}

}  // namespace

grpc::Status checkBearerToken(const grpc::ServerContext& context,
                              const std::vector<std::string>& tokens) {
  if (tokens.empty()) return grpc::Status::OK;
  const auto& metadata = context.client_metadata();
  const auto it = metadata.find("authorization");
  if (it == metadata.end())
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                        "authorization: missing; send \"authorization: Bearer <token>\"");
  const std::string_view value(it->second.data(), it->second.size());
  constexpr std::string_view kPrefix = "Bearer ";
  if (value.substr(0, kPrefix.size()) != kPrefix)
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                        "authorization: not a bearer token (expected \"Bearer <token>\")");
  // Fixed-length digests compared in full against every token: the time depends on neither
  // the sent token's length nor on where (or whether) it matches.
  const Digest sent = sha256(value.substr(kPrefix.size()));
  bool ok = false;
  for (const std::string& t : tokens) {
    const Digest accepted = sha256(t);
    ok |= CRYPTO_memcmp(sent.data(), accepted.data(), sent.size()) == 0;
  }
  if (!ok) return grpc::Status(grpc::StatusCode::UNAUTHENTICATED, "authorization: token refused");
  return grpc::Status::OK;
}

bool isLoopbackAddress(const std::string& listen) {
  if (listen.rfind("unix:", 0) == 0 || listen.rfind("unix-abstract:", 0) == 0) return true;
  const size_t colon = listen.rfind(':');
  std::string host = colon == std::string::npos ? listen : listen.substr(0, colon);
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']')
    host = host.substr(1, host.size() - 2);
  if (host == "localhost" || host == "::1") return true;
  in_addr v4{};
  return inet_pton(AF_INET, host.c_str(), &v4) == 1 && (ntohl(v4.s_addr) >> 24) == 127;
}

std::string ServerConfig::validate() const {
  if (data_dir.empty()) return "data_dir: required";
  if (listen.empty()) return "listen: required (host:port)";
  if (const std::string e = limits.validate(); !e.empty()) return "limits." + e;
  if (max_message_bytes < (64 << 10) || max_message_bytes > (64 << 20))
    return "max_message_bytes: must be in [65536, 67108864]";
  if (tls_cert_file.empty() != tls_key_file.empty())
    return "tls: the certificate and the key come together";
  if (!tls_client_ca_file.empty() && tls_cert_file.empty())
    return "tls_client_ca: mutual TLS needs the server's certificate and key";
  for (const std::string& t : tokens)
    if (t.size() < 16) return "tokens: each token must be at least 16 characters";
  if (!(shutdown_grace_s >= 0)) return "shutdown_grace_s: must be >= 0";
  if (max_streams < 1 || max_streams > 10000) return "max_streams: must be in [1, 10000]";
  if (!(stream_idle_s >= 1 && stream_idle_s <= 86400))
    return "stream_idle_s: must be in [1, 86400]";
  if (!isLoopbackAddress(listen) && (tls_cert_file.empty() || tokens.empty()) && !insecure)
    return "listen: " + listen + " is reachable from other machines, so it needs TLS " +
           "(--tls-cert, --tls-key) and a token (--token-file); " +
           (tls_cert_file.empty() && tokens.empty() ? "neither is"
            : tls_cert_file.empty()                 ? "TLS is not"
                                                    : "no token is") +
           " set (pass --insecure to serve it without them anyway)";
  return "";
}

std::vector<std::string> ServerConfig::exposureWarnings() const {
  if (isLoopbackAddress(listen) || (!tls_cert_file.empty() && !tokens.empty())) return {};
  std::string w = "--insecure: other machines can reach " + listen;
  if (tls_cert_file.empty()) w += " in plaintext";
  if (tokens.empty()) w += " without a token (anyone may list, download and delete scans)";
  return {w};
}

class ReconstructionServer::Service final : public pb::Reconstruction::Service {
 public:
  Service(FrameStore& store, JobScheduler& scheduler, const ServerConfig& config)
      : store_(store),
        scheduler_(scheduler),
        config_(config),
        started_(std::chrono::steady_clock::now()),
        reaper_([this] { reapIdle(); }) {}
  ~Service() override {
    {
      std::lock_guard lock(idle_mutex_);
      stop_reaper_ = true;
    }
    idle_cv_.notify_all();
    reaper_.join();
  }

  grpc::Status CreateScan(grpc::ServerContext* c, const pb::CreateScanRequest* r,
                          pb::Scan* out) override {
    return handle(c, "CreateScan", [&] {
      *out = store_.createScan(*r);
      spdlog::info("event=scan_created scan={} size={}x{} peer={}", out->scan_id(),
                   out->intrinsics().width(), out->intrinsics().height(), peerOf(*c));
    });
  }

  grpc::Status GetScan(grpc::ServerContext* c, const pb::GetScanRequest* r,
                       pb::Scan* out) override {
    return handle(c, "GetScan", [&] { *out = store_.getScan(r->scan_id(), true); });
  }

  grpc::Status ListScans(grpc::ServerContext* c, const pb::ListScansRequest*,
                         pb::ListScansResponse* out) override {
    return handle(c, "ListScans", [&] {
      for (pb::Scan& s : store_.listScans()) *out->add_scans() = std::move(s);
    });
  }

  grpc::Status DeleteScan(grpc::ServerContext* c, const pb::DeleteScanRequest* r,
                          pb::DeleteScanResponse*) override {
    return handle(c, "DeleteScan", [&] {
      scheduler_.deleteScan(r->scan_id());
      spdlog::info("event=scan_deleted scan={}", r->scan_id());
    });
  }

  grpc::Status UploadFrames(
      grpc::ServerContext* c,
      grpc::ServerReaderWriter<pb::FrameAck, pb::UploadFramesRequest>* stream) override {
    return handle(c, "UploadFrames", [&] {
      pb::UploadFramesRequest part;
      std::optional<pb::FrameHeader> header;
      std::string bytes;
      int stored = 0, repeated = 0;
      std::string scan_id;
      IdleWatch idle(*this, c);
      while (idle.read(stream, &part)) {
        if (part.has_header()) {
          if (header)
            throw ServiceError(Code::kInvalidArgument,
                               "header: frame " + std::to_string(header->frame_index()) + " got " +
                                   std::to_string(bytes.size()) + " of its " +
                                   std::to_string(header->size_bytes()) +
                                   " bytes before the next header");
          checkFrameHeader(part.header(), store_.limits());
          store_.getScan(part.header().scan_id(), false);  // NOT_FOUND before any data
          header = part.header();
          scan_id = header->scan_id();
          bytes.clear();
          bytes.reserve(header->size_bytes());
        } else if (part.part_case() == pb::UploadFramesRequest::kData) {
          if (!header)
            throw ServiceError(Code::kInvalidArgument, "data: sent before a frame header");
          if (part.data().size() > header->size_bytes() - bytes.size())
            throw ServiceError(Code::kInvalidArgument,
                               "data: frame " + std::to_string(header->frame_index()) +
                                   " sent more than its size_bytes (" +
                                   std::to_string(header->size_bytes()) + ")");
          bytes += part.data();
        } else {
          throw ServiceError(Code::kInvalidArgument, "part: neither header nor data");
        }
        if (header && bytes.size() == header->size_bytes()) {
          const PutFrameResult result = store_.putFrame(*header, bytes);
          (result.result == pb::FrameAck::STORED ? stored : repeated) += 1;
          pb::FrameAck ack;
          ack.set_scan_id(header->scan_id());
          ack.set_frame_index(header->frame_index());
          ack.set_result(result.result);
          ack.set_crc32(result.crc32);
          ack.set_frames_stored(result.frames_stored);
          header.reset();
          if (!stream->Write(ack)) break;  // the client went away; what is stored stays
        }
      }
      if (idle.expired())
        throw ServiceError(Code::kDeadlineExceeded,
                           "upload: nothing received for " +
                               std::to_string(int(config_.stream_idle_s)) +
                               " s (stream_idle_s); the stream was closed, what was "
                               "acknowledged is stored");
      if (header)
        throw ServiceError(Code::kInvalidArgument,
                           "data: the stream ended inside frame " +
                               std::to_string(header->frame_index()) + " (" +
                               std::to_string(bytes.size()) + " of " +
                               std::to_string(header->size_bytes()) + " bytes)");
      if (stored || repeated)
        spdlog::info("event=frames_uploaded scan={} stored={} already_stored={}", scan_id, stored,
                     repeated);
    });
  }

  grpc::Status StartReconstruction(grpc::ServerContext* c, const pb::StartReconstructionRequest* r,
                                   pb::Job* out) override {
    return handle(c, "StartReconstruction",
                  [&] { *out = scheduler_.submit(r->scan_id(), r->options()); });
  }

  grpc::Status GetJob(grpc::ServerContext* c, const pb::GetJobRequest* r, pb::Job* out) override {
    return handle(c, "GetJob", [&] { *out = scheduler_.get(r->job_id()); });
  }

  grpc::Status ListJobs(grpc::ServerContext* c, const pb::ListJobsRequest* r,
                        pb::ListJobsResponse* out) override {
    return handle(c, "ListJobs", [&] {
      if (!r->scan_id().empty()) store_.getScan(r->scan_id(), false);
      for (pb::Job& j : scheduler_.list(r->scan_id())) *out->add_jobs() = std::move(j);
    });
  }

  grpc::Status WatchJob(grpc::ServerContext* c, const pb::WatchJobRequest* r,
                        grpc::ServerWriter<pb::Job>* writer) override {
    return handle(c, "WatchJob", [&] {
      const double interval = r->update_interval_s() == 0 ? 0.5 : r->update_interval_s();
      if (!(interval >= 0.05 && interval <= 3600))
        throw ServiceError(Code::kInvalidArgument,
                           "update_interval_s: must be 0 or in [0.05, 3600]");
      const auto period =
          std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(interval));
      uint64_t seen = scheduler_.version();
      pb::Job last = scheduler_.get(r->job_id());
      if (!writer->Write(last)) return;
      while (!terminal(last.state())) {
        const auto sent_at = Clock::now();
        while (!c->IsCancelled() && !scheduler_.stopping()) {  // wait for a change of this job
          seen = scheduler_.waitForChange(seen, Clock::now() + std::chrono::milliseconds(200));
          pb::Job now = scheduler_.get(r->job_id());
          if (now.SerializeAsString() != last.SerializeAsString()) break;
        }
        if (c->IsCancelled())
          throw ServiceError(Code::kCancelled, "watch: cancelled or past its deadline");
        std::this_thread::sleep_until(sent_at + period);  // at most one update per interval
        pb::Job now = scheduler_.get(r->job_id());
        if (scheduler_.stopping() && !terminal(now.state())) {
          writer->Write(now);
          throw ServiceError(Code::kUnavailable,
                             "server: shutting down; the job is queued again for the next start");
        }
        last = std::move(now);
        if (!writer->Write(last)) return;
      }
    });
  }

  grpc::Status CancelJob(grpc::ServerContext* c, const pb::CancelJobRequest* r,
                         pb::Job* out) override {
    return handle(c, "CancelJob", [&] { *out = scheduler_.cancel(r->job_id()); });
  }

  grpc::Status GetEsdf(grpc::ServerContext* c, const pb::GetResultRequest* r,
                       grpc::ServerWriter<pb::EsdfChunk>* writer) override {
    return handle(c, "GetEsdf", [&] {
      const uint32_t chunk = chunkBytes(r->chunk_bytes());
      checkSucceeded(r->job_id());
      // Read once: checked against the manifest (DATA_LOSS unless as written), then parsed.
      std::istringstream bytes(store_.readResult(r->job_id(), "esdf.esdf"));
      const DenseGrid grid = readDenseGrid(bytes, "esdf.esdf of job " + r->job_id());
      const GridSpec& g = grid.spec();
      const std::string_view all(reinterpret_cast<const char*>(grid.values().data()),
                                 grid.values().size() * sizeof(float));
      pb::EsdfChunk first;
      pb::GridHeader* h = first.mutable_header();
      h->mutable_origin()->set_x(g.origin_m.x());
      h->mutable_origin()->set_y(g.origin_m.y());
      h->mutable_origin()->set_z(g.origin_m.z());
      h->mutable_voxel_size()->set_x(g.voxel_size_m.x());
      h->mutable_voxel_size()->set_y(g.voxel_size_m.y());
      h->mutable_voxel_size()->set_z(g.voxel_size_m.z());
      h->set_nx(uint32_t(g.dims.x()));
      h->set_ny(uint32_t(g.dims.y()));
      h->set_nz(uint32_t(g.dims.z()));
      h->set_crc32(crc32Of(all));
      for (size_t at = 0; at < all.size() || at == 0; at += chunk) {
        pb::EsdfChunk part = at == 0 ? first : pb::EsdfChunk();
        part.set_value_offset(at / sizeof(float));
        part.set_data(std::string(all.substr(at, chunk)));
        if (c->IsCancelled() || !writer->Write(part)) return;
        if (all.empty()) break;
      }
    });
  }

  grpc::Status GetEsdfVdb(grpc::ServerContext* c, const pb::GetResultRequest* r,
                          grpc::ServerWriter<pb::FileChunk>* writer) override {
    return handle(c, "GetEsdfVdb", [&] { sendFile(c, *r, "esdf.vdb", writer); });
  }

  grpc::Status GetMesh(grpc::ServerContext* c, const pb::GetResultRequest* r,
                       grpc::ServerWriter<pb::FileChunk>* writer) override {
    return handle(c, "GetMesh", [&] { sendFile(c, *r, "mesh.ply", writer); });
  }

  grpc::Status GetServerInfo(grpc::ServerContext* c, const pb::GetServerInfoRequest*,
                             pb::ServerInfo* out) override {
    return handle(c, "GetServerInfo", [&] {
      out->set_version(NGPMPC_VERSION);
      out->set_tls(!config_.tls_cert_file.empty());
      out->set_mutual_tls(!config_.tls_client_ca_file.empty());
      out->set_token_required(!config_.tokens.empty());
      out->set_loopback_only(isLoopbackAddress(config_.listen));
      // validate() lets an exposed listen start only with --insecure: a warning is that case.
      for (const std::string& w : config_.exposureWarnings()) out->add_warnings(w);
      out->set_insecure(out->warnings_size() > 0);
      pb::ServerLimits& l = *out->mutable_limits();
      const FrameLimits& f = store_.limits();
      l.set_max_streams(uint32_t(config_.max_streams));
      l.set_stream_idle_s(config_.stream_idle_s);
      l.set_max_queued_jobs(uint32_t(config_.scheduler.max_queued_jobs));
      l.set_max_scans(f.max_scans);
      l.set_max_store_bytes(f.max_store_bytes);
      l.set_min_free_bytes(f.min_free_bytes);
      l.set_max_job_memory_bytes(scheduler_.maxJobMemory());
      l.set_max_frame_bytes(f.max_frame_bytes);
      l.set_max_frames_per_scan(f.max_frames_per_scan);
      l.set_max_message_bytes(uint64_t(config_.max_message_bytes));
      out->set_store_bytes(store_.storedBytes());
      out->set_free_bytes(store_.freeBytes());
      out->set_scans(uint32_t(store_.scanCount()));
      out->set_workers(uint32_t(config_.scheduler.workers));
      out->set_uptime_s(
          std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count());
    });
  }

 private:
  // An upload stream's last activity, watched by the reaper thread, which cancels the call once
  // it has been idle for stream_idle_s.
  class IdleWatch {
   public:
    IdleWatch(Service& service, grpc::ServerContext* context) : s_(service), c_(context) {
      std::lock_guard lock(s_.idle_mutex_);
      s_.watched_[c_] = {Clock::now(), false};
    }
    ~IdleWatch() {
      std::lock_guard lock(s_.idle_mutex_);
      s_.watched_.erase(c_);
    }
    template <typename Stream, typename Message>
    bool read(Stream* stream, Message* m) {
      const bool ok = stream->Read(m);
      std::lock_guard lock(s_.idle_mutex_);
      s_.watched_[c_].last = Clock::now();
      return ok && !s_.watched_[c_].expired;
    }
    bool expired() const {
      std::lock_guard lock(s_.idle_mutex_);
      return s_.watched_.at(c_).expired;
    }

   private:
    Service& s_;
    grpc::ServerContext* c_;
  };
  struct Activity {
    Clock::time_point last;
    bool expired = false;
  };

  void reapIdle() {
    const auto idle = std::chrono::duration_cast<Clock::duration>(
        std::chrono::duration<double>(config_.stream_idle_s));
    std::unique_lock lock(idle_mutex_);
    while (!stop_reaper_) {
      idle_cv_.wait_for(lock, std::chrono::milliseconds(250));
      for (auto& [context, activity] : watched_)
        if (!activity.expired && Clock::now() - activity.last > idle) {
          activity.expired = true;
          spdlog::warn("event=stream_idle_closed peer={} idle_s={}", context->peer(),
                       config_.stream_idle_s);
          context->TryCancel();
        }
    }
  }

  // One of max_streams slots for a streaming call, held for the call's life.
  class StreamSlot {
   public:
    explicit StreamSlot(Service& s) : s_(s) {
      if (s_.streams_.fetch_add(1) >= s_.config_.max_streams) {
        s_.streams_.fetch_sub(1);
        throw ServiceError(Code::kResourceExhausted,
                           "streams: " + std::to_string(s_.config_.max_streams) +
                               " streaming calls are open, the limit (max_streams); retry "
                               "when one has ended");
      }
    }
    ~StreamSlot() { s_.streams_.fetch_sub(1); }

   private:
    Service& s_;
  };

  template <typename F>
  grpc::Status handle(grpc::ServerContext* c, const char* method, F&& body) {
    if (grpc::Status auth = checkBearerToken(*c, config_.tokens); !auth.ok()) {
      spdlog::warn("event=auth_refused method={} peer={} reason=\"{}\"", method, peerOf(*c),
                   auth.error_message());
      return auth;
    }
    const std::string_view m(method);
    const bool streaming = m == "UploadFrames" || m == "WatchJob" || m == "GetEsdf" ||
                           m == "GetEsdfVdb" || m == "GetMesh";
    if (scheduler_.stopping() && (m == "CreateScan" || m == "UploadFrames" ||
                                  m == "StartReconstruction" || m == "DeleteScan"))
      return grpc::Status(grpc::StatusCode::UNAVAILABLE,
                          "server: shutting down; it takes no new work (retry after restart)");
    try {
      std::optional<StreamSlot> slot;
      if (streaming) slot.emplace(*this);
      body();
      return grpc::Status::OK;
    } catch (const ServiceError& e) {
      if (e.code() == Code::kInternal)
        spdlog::error("event=rpc_failed method={} code={} reason=\"{}\"", method, int(e.code()),
                      e.what());
      else
        spdlog::info("event=rpc_refused method={} code={} reason=\"{}\"", method, int(e.code()),
                     e.what());
      return toStatus(e);
    } catch (const std::exception& e) {
      spdlog::error("event=rpc_failed method={} reason=\"{}\"", method, e.what());
      return grpc::Status(grpc::StatusCode::INTERNAL, e.what());
    }
  }

  void checkSucceeded(const std::string& job_id) {
    const pb::Job job = scheduler_.get(job_id);
    if (job.state() != pb::JOB_SUCCEEDED)
      throw ServiceError(Code::kFailedPrecondition, "job_id: " + job_id + " is " +
                                                        pb::JobState_Name(job.state()) +
                                                        "; results exist once it has SUCCEEDED");
  }

  void sendFile(grpc::ServerContext* c, const pb::GetResultRequest& r, const char* name,
                grpc::ServerWriter<pb::FileChunk>* writer) {
    const uint32_t chunk = chunkBytes(r.chunk_bytes());
    checkSucceeded(r.job_id());
    const std::string bytes = store_.readResult(r.job_id(), name);
    for (size_t at = 0; at < bytes.size() || at == 0; at += chunk) {
      pb::FileChunk part;
      if (at == 0) {
        part.set_total_bytes(bytes.size());
        part.set_crc32(crc32Of(bytes));
      }
      part.set_offset(at);
      part.set_data(bytes.substr(at, chunk));
      if (c->IsCancelled() || !writer->Write(part)) return;
      if (bytes.empty()) break;
    }
  }

  FrameStore& store_;
  JobScheduler& scheduler_;
  const ServerConfig& config_;
  const std::chrono::steady_clock::time_point started_;
  std::atomic<int> streams_{0};
  mutable std::mutex idle_mutex_;
  std::condition_variable idle_cv_;
  std::map<grpc::ServerContext*, Activity> watched_;
  bool stop_reaper_ = false;
  std::thread reaper_;  ///< last: starts once everything above exists
};

namespace {

std::string readPem(const std::string& path, const char* what) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(std::string(what) + ": cannot read " + path);
  return std::string(std::istreambuf_iterator<char>(in), {});
}
}  // namespace

ReconstructionServer::ReconstructionServer(const ServerConfig& config) : config_(config) {
  if (const std::string e = config_.validate(); !e.empty())
    throw std::invalid_argument("server config: " + e);
  store_ = std::make_unique<FrameStore>(config_.data_dir, config_.limits);
  const RecoveryReport& rec = store_->recovery();
  spdlog::info(
      "event=store_opened data={} scans={} frames={} jobs={} orphans_removed={} "
      "missing_frames={} interrupted_jobs={}",
      config_.data_dir.string(), rec.scans, rec.frames, rec.jobs, rec.orphan_files_removed,
      rec.missing_frames, rec.interrupted_jobs.size());
  scheduler_ = std::make_unique<JobScheduler>(*store_, config_.scheduler);
  service_ = std::make_unique<Service>(*store_, *scheduler_, config_);

  std::shared_ptr<grpc::ServerCredentials> credentials;
  if (!config_.tls_cert_file.empty()) {
    grpc::SslServerCredentialsOptions ssl(
        config_.tls_client_ca_file.empty()
            ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
            : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
    ssl.pem_key_cert_pairs.push_back({readPem(config_.tls_key_file, "tls key"),
                                      readPem(config_.tls_cert_file, "tls certificate")});
    if (!config_.tls_client_ca_file.empty())
      ssl.pem_root_certs = readPem(config_.tls_client_ca_file, "tls client CA");
    credentials = grpc::SslServerCredentials(ssl);
  } else {
    credentials = grpc::InsecureServerCredentials();
  }
  grpc::EnableDefaultHealthCheckService(true);
  grpc::ServerBuilder builder;
  builder.AddListeningPort(config_.listen, credentials, &port_);
  builder.RegisterService(service_.get());
  if (config_.reflection) {
    reflection_ = std::make_unique<ReflectionService>(
        std::vector<std::string>{kServiceName, "grpc.health.v1.Health",
                                 "grpc.reflection.v1alpha.ServerReflection"},
        [tokens = config_.tokens](const grpc::ServerContext& c) {
          grpc::Status status = checkBearerToken(c, tokens);
          if (!status.ok())
            spdlog::warn("event=auth_refused method=ServerReflectionInfo peer={} reason=\"{}\"",
                         c.peer(), status.error_message());
          return status;
        });
    builder.RegisterService(reflection_.get());
  }
  // Threads for the streams, the unary calls beside them and gRPC's own; past this, gRPC
  // itself answers RESOURCE_EXHAUSTED.
  grpc::ResourceQuota quota("ngpmpc-server");
  quota.SetMaxThreads(config_.max_streams + 32);
  builder.SetResourceQuota(quota);
  builder.SetMaxReceiveMessageSize(config_.max_message_bytes);
  builder.SetMaxSendMessageSize(config_.max_message_bytes);
  server_ = builder.BuildAndStart();
  if (!server_ || port_ == 0) throw std::runtime_error("listen: cannot bind " + config_.listen);
  server_->GetHealthCheckService()->SetServingStatus(kServiceName, true);
  server_->GetHealthCheckService()->SetServingStatus("", true);
  spdlog::info("event=listening address={} port={} tls={} mutual_tls={} tokens={} reflection={}",
               config_.listen, port_, !config_.tls_cert_file.empty(),
               !config_.tls_client_ca_file.empty(), config_.tokens.size(), config_.reflection);
  for (const std::string& w : config_.exposureWarnings())
    spdlog::warn("event=insecure_listen address={} tls={} tokens={} reason=\"{}\"", config_.listen,
                 !config_.tls_cert_file.empty(), config_.tokens.size(), w);
}

ReconstructionServer::~ReconstructionServer() { shutdown(); }

void ReconstructionServer::shutdown() {
  if (shut_down_) return;
  shut_down_ = true;
  spdlog::info("event=shutdown_started grace_s={}", config_.shutdown_grace_s);
  server_->GetHealthCheckService()->SetServingStatus(kServiceName, false);
  server_->GetHealthCheckService()->SetServingStatus("", false);
  scheduler_->shutdown(config_.shutdown_grace_s);  // watchers see stopping() and end
  server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
  server_->Wait();
  spdlog::info("event=shutdown_done");
}

void ReconstructionServer::wait() { server_->Wait(); }

}  // namespace ngpmpc::server
