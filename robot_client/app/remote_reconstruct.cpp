// `ngpmpc-robot reconstruct`: a scan folder (transforms.json + images) to the reconstruction
// server, with resume after a dropped connection or a server restart, then the job followed to
// its end and its ESDF and mesh written locally.

#include <google/protobuf/util/json_util.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <cmath>
#include <fstream>

#include "ngpmpc/common/dense_grid.h"
#include "ngpmpc/robot/reconstruction_client.h"
#include "remote_reconstruct.h"

namespace ngpmpc::robot {

void ServerArgs::add(CLI::App* cmd) {
  cmd->add_option("--server", client.target, "host:port of ngpmpc-server")->capture_default_str();
  cmd->add_option("--token-file", token_file, "file whose first line is the bearer token");
  cmd->add_option("--tls-ca", client.tls_ca_file, "CA of the server's certificate (TLS)");
  cmd->add_option("--tls-cert", client.tls_cert_file, "client certificate (mutual TLS)");
  cmd->add_option("--tls-key", client.tls_key_file, "client key (mutual TLS)");
}

void JobArgs::add(CLI::App* cmd) {
  cmd->add_option("--iterations", iterations, "training steps (0: the server's default)");
  cmd->add_option("--esdf-voxel", esdf_voxel, "ESDF voxel in m (0: 300 x 250 x 90 grid)");
  cmd->add_option("--holdout-every", holdout_every,
                  "hold out every N-th frame for the PSNR (-1: none, 0: the server's default)")
      ->check(CLI::Range(-1, 1000))
      ->capture_default_str();
  cmd->add_option("--unobserved", unobserved, "occupied | free")
      ->check(CLI::IsMember({"occupied", "free"}))
      ->capture_default_str();
}

rpb::JobOptions JobArgs::options() const {
  rpb::JobOptions o;
  o.set_iterations(iterations);
  o.set_esdf_voxel_m(esdf_voxel);
  o.set_holdout_every(holdout_every);
  o.set_unobserved(unobserved == "free" ? rpb::UNOBSERVED_FREE : rpb::UNOBSERVED_OCCUPIED);
  return o;
}

ClientOptions ServerArgs::resolve() const {
  ClientOptions o = client;
  if (!token_file.empty()) {
    std::ifstream in(token_file);
    std::string token;
    if (!in || !std::getline(in, token) || token.empty())
      throw std::runtime_error("--token-file: no token in " + token_file);
    while (!token.empty() && (token.back() == '\r' || token.back() == ' ')) token.pop_back();
    o.token = token;
  }
  return o;
}

rpb::Job reconstructOnServer(ReconstructionClient& client, const std::string& scan_id,
                             const rpb::JobOptions& options, double timeout_s,
                             const std::filesystem::path& out) {
  const rpb::Job job = client.startReconstruction(scan_id, options);
  spdlog::info("job={} queued at position {}", job.job_id(), job.queue_position());
  uint32_t last_logged = 0;
  const rpb::Job done = client.watch(
      job.job_id(), timeout_s,
      [&](const rpb::Job& j) {
        if (j.iteration() >= last_logged + 100 || j.stage() == rpb::STAGE_EXTRACTING) {
          last_logged = j.iteration();
          spdlog::info("job={} stage={} iteration={}/{} loss={:.5f} psnr_db={:.2f} eta_s={:.0f}",
                       j.job_id(), rpb::JobStage_Name(j.stage()), j.iteration(),
                       j.iterations_total(), j.loss(), j.psnr_db(), j.eta_s());
        }
      },
      1.0);
  if (done.state() != rpb::JOB_SUCCEEDED)
    throw std::runtime_error("job " + done.job_id() + " ended " + rpb::JobState_Name(done.state()) +
                             ": " + done.error());
  std::filesystem::create_directories(out);
  writeDenseGrid(out / "esdf.esdf", client.fetchEsdf(done.job_id()));
  std::ofstream(out / "esdf.vdb", std::ios::binary) << client.fetchEsdfVdb(done.job_id());
  std::ofstream(out / "mesh.ply", std::ios::binary) << client.fetchMesh(done.job_id());
  std::ofstream(out / "report.json") << done.summary().report_json() << "\n";
  spdlog::info("job={} succeeded in {:.1f} s: esdf.esdf, esdf.vdb, mesh.ply -> {}", done.job_id(),
               done.summary().total_s(), out.string());
  return done;
}

std::function<int()> addServerInfoCommand(CLI::App& app) {
  CLI::App* cmd = app.add_subcommand(
      "server-info", "print ngpmpc-server's version, security, limits and store use as JSON");
  auto server = std::make_shared<ServerArgs>();
  server->add(cmd);
  return [cmd, server]() -> int {
    if (!cmd->parsed()) return -1;
    ReconstructionClient client(server->resolve());
    const rpb::ServerInfo info = client.serverInfo();
    for (const std::string& w : info.warnings()) spdlog::warn("server: {}", w);
    std::string json;
    google::protobuf::util::JsonPrintOptions o;
    o.add_whitespace = true;
    o.always_print_primitive_fields = true;
    o.preserve_proto_field_names = true;
    (void)google::protobuf::util::MessageToJsonString(info, &json, o);
    std::printf("%s", json.c_str());
    return 0;
  };
}

std::function<int()> addRemoteReconstructCommand(CLI::App& app) {
  CLI::App* cmd = app.add_subcommand(
      "reconstruct", "upload a scan folder to ngpmpc-server, reconstruct, fetch ESDF and mesh");
  struct Args {
    ServerArgs server;
    std::string scan, out, resume_scan;
    JobArgs job;
    double retry_s = 120, timeout_s = 7200;
  };
  auto a = std::make_shared<Args>();
  a->server.add(cmd);
  cmd->add_option("--scan", a->scan, "DIR/transforms.json")->required()->check(CLI::ExistingFile);
  cmd->add_option("--out", a->out, "folder for esdf.esdf, esdf.vdb, mesh.ply, job.json")
      ->required();
  cmd->add_option("--resume-scan", a->resume_scan,
                  "continue the upload into this scan id (printed by an earlier run)");
  a->job.add(cmd);
  cmd->add_option("--retry-s", a->retry_s, "keep retrying an unreachable server this long")
      ->capture_default_str();
  cmd->add_option("--timeout-s", a->timeout_s, "give up on the job after this long")
      ->capture_default_str();
  return [cmd, a]() -> int {
    if (!cmd->parsed()) return -1;
    const ClientOptions options = a->server.resolve();
    ReconstructionClient client(options);
    client.waitUntilServing(a->retry_s);
    try {
      for (const std::string& w : client.serverInfo().warnings()) spdlog::warn("server: {}", w);
    } catch (const RpcError& e) {
      if (e.code() != grpc::StatusCode::UNIMPLEMENTED) throw;  // a server before GetServerInfo
    }
    CameraIntrinsics k;
    Eigen::AlignedBox3d workspace;
    const std::vector<UploadFrame> frames =
        ReconstructionClient::framesOfDataset(a->scan, &k, &workspace);
    const std::string scan_id =
        a->resume_scan.empty()
            ? client.createScan(k, workspace, "base", a->scan, uint32_t(frames.size())).scan_id()
            : a->resume_scan;
    spdlog::info("scan={} frames={} server={}", scan_id, frames.size(), options.target);
    size_t acked = 0;
    const UploadProgress up = client.uploadWithRetry(scan_id, frames, a->retry_s, [&](auto&) {
      if (++acked % 25 == 0) spdlog::info("uploaded {}/{}", acked, frames.size());
    });
    spdlog::info("upload done: stored={} already_stored={} skipped={}", up.stored,
                 up.already_stored, up.skipped);
    reconstructOnServer(client, scan_id, a->job.options(), a->timeout_s, a->out);
    return 0;
  };
}

}  // namespace ngpmpc::robot
