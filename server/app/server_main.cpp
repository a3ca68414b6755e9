// ngpmpc-server: the reconstruction server. Takes scans over gRPC, stores every frame durably,
// trains the NGP field per job and serves the mesh and the ESDF.

#include <signal.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <fstream>
#include <thread>

#include "ngpmpc/common/progress.h"
#include "ngpmpc/server/service.h"

namespace {

std::vector<std::string> readTokens(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("--token-file: cannot read " + path);
  std::vector<std::string> tokens;
  std::string line;
  while (std::getline(in, line)) {
    while (!line.empty() && (line.back() == '\r' || line.back() == ' ')) line.pop_back();
    if (!line.empty() && line[0] != '#') tokens.push_back(line);
  }
  if (tokens.empty()) throw std::runtime_error("--token-file: " + path + " holds no token");
  return tokens;
}

}  // namespace

int main(int argc, char** argv) {
  using ngpmpc::server::ServerConfig;
  CLI::App app{
      "ngpmpc-server: the reconstruction server (gRPC service ngpmpc.reconstruction.v1)\n"
      "Every option can also come from a config file (--config, TOML/INI: key = value)."};
  ServerConfig c;
  std::string data_dir, token_file, port_file, log_level = "info";
  uint64_t max_frame_bytes = c.limits.max_frame_bytes, max_scan_bytes = c.limits.max_scan_bytes;
  uint32_t max_frames = c.limits.max_frames_per_scan, max_width = c.limits.max_image_width,
           max_height = c.limits.max_image_height;
  int iterations = c.scheduler.defaults.trainer.iterations;
  app.set_config("--config", "", "read options from this file (TOML/INI)");
  app.add_option("--data", data_dir, "data directory (frames, results, meta.sqlite)")->required();
  app.add_option("--listen", c.listen, "host:port to listen on (port 0: any free port)")
      ->capture_default_str();
  app.add_option("--port-file", port_file, "write the bound port here once listening");
  app.add_option("--workers", c.scheduler.workers, "jobs trained at once")
      ->check(CLI::Range(1, 64))
      ->capture_default_str();
  app.add_option("--max-attempts", c.scheduler.max_attempts,
                 "runs of a job interrupted by crashes before it is reported failed")
      ->check(CLI::Range(1, 10))
      ->capture_default_str();
  app.add_option("--default-iterations", iterations, "training steps of a job that names none")
      ->check(CLI::Range(1, 1000000))
      ->capture_default_str();
  app.add_option("--max-frame-bytes", max_frame_bytes, "largest encoded frame")
      ->capture_default_str();
  app.add_option("--max-frames-per-scan", max_frames, "frames in one scan")->capture_default_str();
  app.add_option("--max-scan-bytes", max_scan_bytes, "encoded bytes in one scan")
      ->capture_default_str();
  app.add_option("--max-image-width", max_width, "pixels")->capture_default_str();
  app.add_option("--max-image-height", max_height, "pixels")->capture_default_str();
  app.add_option("--max-message-bytes", c.max_message_bytes, "largest gRPC message")
      ->capture_default_str();
  app.add_option("--max-scans", c.limits.max_scans, "scans the store holds at once")
      ->capture_default_str();
  app.add_option("--max-store-bytes", c.limits.max_store_bytes,
                 "quota on the encoded frame bytes of all scans (0: none)")
      ->capture_default_str();
  app.add_option("--min-free-bytes", c.limits.min_free_bytes,
                 "free space an upload must leave on the data disk (at most a twentieth of it)")
      ->capture_default_str();
  app.add_option("--max-streams", c.max_streams,
                 "streaming calls (uploads, watches, downloads) served at once")
      ->check(CLI::Range(1, 10000))
      ->capture_default_str();
  app.add_option("--stream-idle-s", c.stream_idle_s,
                 "an upload stream that sends nothing this long is closed")
      ->check(CLI::Range(1.0, 86400.0))
      ->capture_default_str();
  app.add_option("--max-job-memory", c.scheduler.max_job_memory_bytes,
                 "bytes a job may use at its estimated peak (0: half of physical memory)")
      ->capture_default_str();
  app.add_option("--max-queued-jobs", c.scheduler.max_queued_jobs, "jobs waiting at once")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  app.add_option("--tls-cert", c.tls_cert_file, "PEM certificate chain (enables TLS)");
  app.add_option("--tls-key", c.tls_key_file, "PEM private key");
  app.add_option("--tls-client-ca", c.tls_client_ca_file,
                 "PEM CA bundle: require and verify client certificates (mutual TLS)");
  app.add_option("--token-file", token_file,
                 "accepted bearer tokens, one per line (every call must carry one)");
  app.add_flag("--insecure", c.insecure,
               "serve a non-loopback --listen address without TLS and a token (refused "
               "otherwise; logs a warning)");
  app.add_flag("--reflection", c.reflection,
               "enable gRPC server reflection (behind the token, like every method)");
  app.add_option("--shutdown-grace", c.shutdown_grace_s,
                 "seconds running jobs get to finish on SIGTERM before they are queued again")
      ->check(CLI::Range(0.0, 86400.0))
      ->capture_default_str();
  app.add_option("--log-level", log_level, "trace | debug | info | warn | error")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}))
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e%z level=%l %v");
  spdlog::set_level(spdlog::level::from_str(log_level));
  ngpmpc::Progress::setEnabled(false);  // progress goes to the structured log instead

  // SIGTERM and SIGINT are taken by a waiting thread; block them before any thread starts.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  try {
    c.data_dir = data_dir;
    c.limits.max_frame_bytes = max_frame_bytes;
    c.limits.max_frames_per_scan = max_frames;
    c.limits.max_scan_bytes = max_scan_bytes;
    c.limits.max_image_width = max_width;
    c.limits.max_image_height = max_height;
    c.scheduler.defaults.trainer.iterations = iterations;
    if (!token_file.empty()) c.tokens = readTokens(token_file);
    ngpmpc::server::ReconstructionServer server(c);
    if (!port_file.empty()) {
      const std::string tmp = port_file + ".tmp";
      std::ofstream(tmp) << server.port() << "\n";
      std::rename(tmp.c_str(), port_file.c_str());
    }
    int signal_number = 0;
    sigwait(&signals, &signal_number);
    spdlog::info("event=signal signal={}", signal_number == SIGTERM ? "SIGTERM" : "SIGINT");
    server.shutdown();
  } catch (const std::exception& e) {
    spdlog::error("event=fatal reason=\"{}\"", e.what());
    std::fprintf(stderr, "ngpmpc-server: %s\n", e.what());
    return 1;
  }
  return 0;
}
