// `ngpmpc demo` end to end with small settings: the three processes start, the robot scans and
// reaches, the summary is printed, and nothing is left running afterwards; Ctrl-C during the run
// stops every process the demo started.

#include <gtest/gtest.h>

#include <filesystem>
#include <thread>

#include "child_process.h"

namespace fs = std::filesystem;

namespace {

const fs::path kOut = fs::temp_directory_path() / ("ngpmpc_demo_test_" + std::to_string(getpid()));

// Processes whose command line holds `needle` (the demo's bus name is unique to the demo).
int processesWith(const std::string& needle) {
  int n = 0;
  for (const auto& e : fs::directory_iterator("/proc")) {
    const std::string pid = e.path().filename().string();
    if (pid.find_first_not_of("0123456789") != std::string::npos) continue;
    std::ifstream in(e.path() / "cmdline");
    std::string cmdline(std::istreambuf_iterator<char>(in), {});
    for (char& c : cmdline)
      if (c == '\0') c = ' ';
    n += cmdline.find(needle) != std::string::npos;
  }
  return n;
}

std::vector<std::string> smallDemo(const fs::path& out) {
  return {NGPMPC_CLI,      "demo",
          "--out",         out.string(),
          "--views",       "5",
          "--size",        "160x120",
          "--iterations",  "10",
          "--goals",       "1",
          "--pairs",       "1",
          "--particles",   std::to_string(NGPMPC_DEMO_PARTICLES),
          "--reach-steps", std::to_string(NGPMPC_DEMO_REACH_STEPS)};
}

}  // namespace

TEST(Demo, RunsTheSystemEndToEndAndStopsEveryProcess) {
  fs::create_directories(kOut);
  ngpmpc::test::ChildProcess demo(smallDemo(kOut / "run"), (kOut / "run.log").string());
  ASSERT_EQ(demo.wait(900), 0) << demo.log();
  const std::string log = demo.log();
  for (const char* line :
       {"== 3/6 ngpmpc-robot run", "scan (wrist camera, bus)       5 views",
        "reconstruction (server, CPU)   10 steps", "Table I (reconstructed ESDF)",
        "Table II (reconstructed ESDF)", "robot | scan done"})
    EXPECT_NE(log.find(line), std::string::npos) << line << "\n" << log;
  for (const char* file :
       {"mesh.ply", "esdf_metrics.json", "control_metrics.json", "robot.json",
        "reconstruction/esdf.vdb", "pictures/sdf_slice.png", "logs/server.log", "logs/bridge.log",
        "logs/robot.log", "logs/reference.log", "control_reference.json"})
    EXPECT_TRUE(fs::exists(kOut / "run" / file)) << file;
  EXPECT_EQ(processesWith("ngpmpc-demo-" + std::to_string(demo.pid())), 0);
}

TEST(Demo, CtrlCStopsEveryProcessItStarted) {
  fs::create_directories(kOut);
  ngpmpc::test::ChildProcess demo(smallDemo(kOut / "interrupted"),
                                  (kOut / "interrupted.log").string());
  const std::string bus = "ngpmpc-demo-" + std::to_string(demo.pid());
  for (int i = 0; i < 3000 && demo.log().find("robot | view 1/") == std::string::npos; ++i) {
    ASSERT_LT(demo.wait(0), 0) << demo.log();
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_GE(processesWith(bus), 2) << "bridge and robot should be running";
  demo.signal(SIGINT);
  const int rc = demo.wait(60);
  EXPECT_NE(rc, 0);
  EXPECT_NE(rc, -1) << "the demo did not stop";
  EXPECT_NE(demo.log().find("interrupted: stopping every process"), std::string::npos)
      << demo.log();
  EXPECT_EQ(processesWith(bus), 0);
  // Table II's runs on the exact ESDF, started beside the robot (their command line names the
  // file they write).
  EXPECT_EQ(processesWith((kOut / "interrupted" / "control_reference.json").string()), 0);
  if (!::testing::Test::HasFailure()) fs::remove_all(kOut);
}
