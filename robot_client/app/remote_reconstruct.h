#pragma once
// The subcommands of ngpmpc-robot that talk to the reconstruction server.

#include <CLI/CLI.hpp>
#include <filesystem>
#include <functional>
#include <string>

#include "ngpmpc/robot/reconstruction_client.h"

namespace ngpmpc::robot {

/// --server, --token-file and the TLS files, shared by every subcommand that uses the server.
struct ServerArgs {
  ClientOptions client;
  std::string token_file;
  void add(CLI::App* cmd);
  /// The client options with the token read from its file.
  ClientOptions resolve() const;
};

/// --iterations, --esdf-voxel, --unobserved and --holdout-every: the job options a robot command
/// may set.
struct JobArgs {
  uint32_t iterations = 0;
  /// -1: every frame trains (a robot's scan is planned for coverage, and a view held out for the
  /// PSNR is coverage lost); 0: the server's default; N: every N-th frame is held out.
  int holdout_every = -1;
  double esdf_voxel = 0;
  std::string unobserved = "occupied";
  void add(CLI::App* cmd);
  rpb::JobOptions options() const;
};

/// Starts a job on a scan, follows it to its end (logging progress) and writes esdf.esdf,
/// esdf.vdb, mesh.ply and report.json to `out`; throws when the job does not succeed.
rpb::Job reconstructOnServer(ReconstructionClient& client, const std::string& scan_id,
                             const rpb::JobOptions& options, double timeout_s,
                             const std::filesystem::path& out);

/// Adds `reconstruct`; the returned runner returns -1 when that subcommand was not chosen.
std::function<int()> addRemoteReconstructCommand(CLI::App& app);
/// `ngpmpc-robot server-info`: the server's GetServerInfo as JSON on standard output.
std::function<int()> addServerInfoCommand(CLI::App& app);
/// Adds `calibrate-hand-eye`; the runner returns -1 when it was not chosen.
std::function<int()> addCalibrateCommand(CLI::App& app);
/// Adds `scan` and `run`; the runner returns -1 when neither was chosen.
std::function<int()> addScanCommands(CLI::App& app);

}  // namespace ngpmpc::robot
