// The wrist scan end to end with separate processes: ngpmpc-bridge (simulated arm on the mock
// bus), ngpmpc-server and `ngpmpc-robot scan` with the simulated wrist camera. The server is
// killed during the scan and restarted: the robot retries with backoff, resumes, and the scan
// completes with every frame stored once.

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "child_process.h"
#include "ngpmpc/robot/reconstruction_client.h"

namespace fs = std::filesystem;

namespace {

const fs::path kOut = fs::temp_directory_path() / ("ngpmpc_scan_test_" + std::to_string(getpid()));

int waitForPort(const fs::path& port_file, ngpmpc::test::ChildProcess& p) {
  for (int i = 0; i < 3000 && !fs::exists(port_file); ++i) {
    if (p.wait(0) >= 0) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  int port = 0;
  std::ifstream(port_file) >> port;
  return port;
}

}  // namespace

TEST(WristScan, ServerKilledDuringTheScanResumesWithoutSendingFramesTwice) {
  fs::remove_all(kOut);
  fs::create_directories(kOut);
  const std::string bus = "mock:scan_test_" + std::to_string(getpid());
  ngpmpc::test::ChildProcess bridge({NGPMPC_BRIDGE, "--bus", bus}, (kOut / "bridge.log").string());
  const fs::path data = kOut / "data";
  auto server = std::make_unique<ngpmpc::test::ChildProcess>(
      std::vector<std::string>{NGPMPC_SERVER, "--data", data.string(), "--listen", "127.0.0.1:0",
                               "--port-file", (kOut / "port").string()},
      (kOut / "server1.log").string());
  const int port = waitForPort(kOut / "port", *server);
  ASSERT_GT(port, 0) << server->log();
  const std::string target = "127.0.0.1:" + std::to_string(port);
  const fs::path summary = kOut / "scan.json";
  ngpmpc::test::ChildProcess robot(
      {NGPMPC_ROBOT, "scan", "--server", target, "--can", bus, "--camera",
       std::string("sim:") + NGPMPC_SOURCE_DIR + "/sim/scenes/tabletop-1.json", "--views", "8",
       "--size", "160x120", "--reach-steps", "200", "--particles",
       std::to_string(NGPMPC_HIL_PARTICLES), "--json", summary.string()},
      (kOut / "robot.log").string());

  // Kill the server once a few frames are stored, keep it down for a while, restart it.
  ngpmpc::robot::ClientOptions o;
  o.target = target;
  o.call_timeout_s = 2;
  ngpmpc::robot::ReconstructionClient client(o);
  uint32_t before_kill = 0;
  for (int i = 0; i < 1200 && before_kill < 3; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    try {
      const auto scans = client.listScans();
      if (!scans.empty()) before_kill = scans[0].frame_count();
    } catch (const std::exception&) {
    }
    ASSERT_LT(robot.wait(0), 0) << "the robot ended early:\n" << robot.log();
  }
  ASSERT_GE(before_kill, 3u) << robot.log();
  server->signal(SIGKILL);
  server->wait(10);
  // Down at least 4 s, and until the robot has found it gone (a move can outlast 4 s in the
  // sanitizer build, and only an upload notices).
  std::this_thread::sleep_for(std::chrono::seconds(4));
  for (int i = 0; i < 1200 && robot.log().find("retrying in") == std::string::npos; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  server = std::make_unique<ngpmpc::test::ChildProcess>(
      std::vector<std::string>{NGPMPC_SERVER, "--data", data.string(), "--listen", target},
      (kOut / "server2.log").string());

  ASSERT_EQ(robot.wait(300), 0) << robot.log();
  nlohmann::json s = nlohmann::json::parse(std::ifstream(summary));
  s = s["scan"];
  EXPECT_EQ(s["views_reached"], 8) << s.dump();
  EXPECT_EQ(s["frames_captured"], 8);
  EXPECT_EQ(s["frames_on_server"], 8);
  EXPECT_EQ(s["frames_sent_again"], 0) << "a frame was uploaded twice";
  EXPECT_GE(s["upload_retries"].get<int>(), 1) << "the kill was not noticed";
  EXPECT_NE(robot.log().find("retrying in"), std::string::npos);
  // A move ends once the tool has stayed within --arrive-mm (2 mm) and --arrive-deg (5 degrees)
  // of its view, else after all its --reach-steps (200); braking to rest moves it a fraction of
  // a millimetre.
  ASSERT_EQ(s["moves"].size(), 8u) << s.dump();
  int arrived = 0;
  for (const nlohmann::json& m : s["moves"]) {
    if (m["arrived"].get<bool>()) {
      ++arrived;
      EXPECT_LT(m["steps"].get<int>(), 200) << m.dump();
      EXPECT_LE(m["error_mm"].get<double>(), 2.5) << m.dump();
      EXPECT_LE(m["error_deg"].get<double>(), 5.5) << m.dump();
    } else {
      EXPECT_EQ(m["steps"].get<int>(), 200) << m.dump();
    }
  }
  // The sanitizer build's controller overruns its period and may not arrive in time.
  if (NGPMPC_HIL_TIMING_CHECKS) {
    EXPECT_GE(arrived, 4) << s.dump();
  }
  // Every frame the server holds is one the robot captured, each once.
  client.waitUntilServing(10);
  const auto scan = client.getScan(s["scan_id"].get<std::string>());
  ASSERT_EQ(scan.frames_size(), 8);
  for (int i = 0; i < 8; ++i) EXPECT_EQ(scan.frames(i).frame_index(), uint32_t(i));

  // `reach --server --job`: the map comes from the server (checksum verified by the client).
  ngpmpc::robot::rpb::JobOptions jo;
  jo.set_iterations(3);
  jo.set_samples_per_batch(8192);
  jo.set_esdf_voxel_m(0.03);
  ngpmpc::robot::ClientOptions slow = o;
  slow.call_timeout_s = 60;
  ngpmpc::robot::ReconstructionClient jobs(slow);
  const auto job = jobs.startReconstruction(s["scan_id"].get<std::string>(), jo);
  ASSERT_EQ(jobs.watch(job.job_id(), 600).state(), ngpmpc::robot::rpb::JOB_SUCCEEDED);
  ngpmpc::test::ChildProcess reach(
      {NGPMPC_ROBOT, "reach", "--bus", bus, "--server", target, "--job", job.job_id(), "--goal",
       "0.5,0.0,0.35", "--steps", "20", "--particles", std::to_string(NGPMPC_HIL_PARTICLES)},
      (kOut / "reach.log").string());
  const int reach_rc = reach.wait(120);
  EXPECT_TRUE(reach_rc == 0 || reach_rc == 3) << reach.log();
  EXPECT_NE(reach.log().find("map of " + job.job_id() + " downloaded"), std::string::npos)
      << reach.log();
  ngpmpc::test::ChildProcess both({NGPMPC_ROBOT, "reach", "--bus", bus, "--server", target, "--job",
                                   job.job_id(), "--esdf", summary.string(), "--goal", "0.5,0,0.3"},
                                  (kOut / "both.log").string());
  EXPECT_EQ(both.wait(30), 1);
  EXPECT_NE(both.log().find("give either --esdf FILE or --server HOST:PORT --job ID"),
            std::string::npos)
      << both.log();

  server->signal(SIGTERM);
  EXPECT_EQ(server->wait(30), 0);
  bridge.signal(SIGTERM);
  bridge.wait(10);
  if (!::testing::Test::HasFailure()) fs::remove_all(kOut);
}
