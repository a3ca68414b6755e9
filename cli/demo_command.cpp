// `ngpmpc demo`: the whole system end to end on a bundled scene, with no hardware. It starts
// ngpmpc-server, ngpmpc-bridge (the simulated arm on a mock CAN bus) and `ngpmpc-robot run` as
// separate processes on loopback: the robot scans the table with the simulated wrist camera and
// streams the frames to the server, the server trains the NGP field and extracts the ESDF, the
// robot downloads it and reaches goals over the bus. The demo then scores the ESDF against the
// exact ground truth (Table I), runs the Table II protocol on it, prints one summary table and
// writes the pictures. Every process it started is stopped, also on Ctrl-C or failure.

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <thread>

#include "commands.h"
#include "ngpmpc/common/child_process.h"
#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/recon/trainer.h"
#include "ngpmpc/sim/control_eval.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"
#include "ngpmpc/sim/plots.h"

namespace ngpmpc::cli {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

volatile std::sig_atomic_t g_interrupted = 0;
void onInterrupt(int) { g_interrupted = 1; }

// The programs sit beside this one once installed, and in their build folders before that.
fs::path program(const char* name, const char* build_path) {
  std::error_code ec;
  const fs::path self = fs::read_symlink("/proc/self/exe", ec);
  if (!ec && fs::exists(self.parent_path() / name)) return self.parent_path() / name;
  if (fs::exists(build_path)) return build_path;
  throw std::runtime_error(std::string(name) + ": not found beside " + self.string() + " nor at " +
                           build_path);
}

// A started program; stopped (SIGTERM, then SIGKILL after 10 s) when destroyed.
class Process {
 public:
  Process(std::string label, const std::vector<std::string>& argv, const fs::path& log,
          int niceness = 0)
      : label_(std::move(label)), log_(log), child_(argv, log.string(), 10.0, true, niceness) {}
  /// Exit status once it has ended, -1 while it runs.
  int poll() { return child_.wait(0); }
  void stop(double grace_s) { child_.stop(grace_s); }
  const std::string& label() const { return label_; }
  const fs::path& log() const { return log_; }

 private:
  std::string label_;
  fs::path log_;
  ChildProcess child_;
};

// Prints the new lines of a log, prefixed, as they appear.
class LogFollower {
 public:
  LogFollower(fs::path path, std::string prefix)
      : path_(std::move(path)), prefix_(std::move(prefix)) {}
  void poll() {
    std::ifstream in(path_);
    if (!in) return;
    in.seekg(std::streamoff(offset_));
    std::string line;
    while (std::getline(in, line)) {
      if (in.eof()) break;  // a partial line: read it next time
      offset_ += line.size() + 1;
      // Drop the timestamp and level of the robot's log lines.
      const size_t at = line.find(" ngpmpc-robot ");
      std::printf("  %s| %s\n", prefix_.c_str(),
                  (at == std::string::npos ? line : line.substr(at + 14)).c_str());
    }
    std::fflush(stdout);
  }

 private:
  fs::path path_;
  std::string prefix_;
  size_t offset_ = 0;
};

std::string tail(const fs::path& log, size_t lines) {
  std::ifstream in(log);
  std::vector<std::string> all;
  std::string line;
  while (std::getline(in, line)) all.push_back(line);
  std::string out;
  for (size_t i = all.size() > lines ? all.size() - lines : 0; i < all.size(); ++i)
    out += "    " + all[i] + "\n";
  return out;
}

// A contact sheet of the first frames the server stored, so a person sees what the camera saw.
void writeContactSheet(const fs::path& frames_dir, const fs::path& png) {
  std::vector<fs::path> files;
  if (fs::is_directory(frames_dir))
    for (const auto& e : fs::directory_iterator(frames_dir)) files.push_back(e.path());
  std::sort(files.begin(), files.end());
  std::vector<cv::Mat> rows, row;
  for (size_t n = 0; n < std::min<size_t>(12, files.size()); ++n) {
    cv::Mat img = cv::imread(files[n].string());
    if (img.empty()) continue;
    cv::resize(img, img, cv::Size(320, 240));
    row.push_back(img);
    if (row.size() == 4) {
      cv::Mat r;
      cv::hconcat(row, r);
      rows.push_back(r);
      row.clear();
    }
  }
  if (rows.empty()) return;
  cv::Mat sheet;
  cv::vconcat(rows, sheet);
  cv::imwrite(png.string(), sheet);
}

}  // namespace

Runner addDemoCommand(CLI::App& app) {
  auto* cmd = app.add_subcommand("demo", "the system end to end on a bundled scene (no hardware)");
  struct Args {
    std::string scene = std::string(NGPMPC_SOURCE_DIR) + "/sim/scenes/tabletop-1.json";
    std::string out = "out/demo";
    int views = 0;  // all the planner keeps
    std::string size = "640x480";
    int iterations = recon::TrainerConfig{}.iterations;  // reconstruct's default
    int samples_per_batch = 0;
    int goals = 3;
    int pairs = 20;
    int particles = robot::MppiOptions{}.particles;
    int reach_steps = 150;
    uint64_t seed = 1;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("--scene", a->scene, "scene file")->check(CLI::ExistingFile);
  cmd->add_option("--out", a->out, "output folder")->capture_default_str();
  cmd->add_option("--views", a->views, "scan views to use (0: every planned one)")
      ->check(CLI::Range(0, 1000));
  cmd->add_option("--size", a->size, "wrist camera image size WxH")->capture_default_str();
  cmd->add_option("--iterations", a->iterations, "NGP training steps on the server")
      ->check(CLI::Range(1, 1000000))
      ->capture_default_str();
  cmd->add_option("--goals", a->goals, "goals the robot reaches over the bus")
      ->check(CLI::Range(0, 20))
      ->capture_default_str();
  cmd->add_option("--pairs", a->pairs, "start-goal pairs of the Table II protocol (0: none)")
      ->check(CLI::Range(0, 200))
      ->capture_default_str();
  cmd->add_option("--particles", a->particles,
                  "MPPI rollouts per control step (robot and Table II)")
      ->check(CLI::Range(8, 100000))
      ->capture_default_str();
  cmd->add_option("--reach-steps", a->reach_steps, "control steps per move between scan views")
      ->check(CLI::Range(20, 5000))
      ->capture_default_str();
  cmd->add_option("--seed", a->seed, "seed")->capture_default_str();
  return [a] {
    const auto t_start = Clock::now();
    auto since = [](Clock::time_point t) {
      return std::chrono::duration<double>(Clock::now() - t).count();
    };
    const fs::path out = fs::absolute(a->out);
    fs::remove_all(out / "server");
    fs::create_directories(out / "pictures");
    fs::create_directories(out / "logs");
    const sim::Scene scene = sim::loadScene(a->scene);
    std::printf("== demo on %s (%zu objects), output in %s\n", scene.name.c_str(),
                scene.objects.size(), out.c_str());
    std::signal(SIGINT, onInterrupt);
    std::signal(SIGTERM, onInterrupt);

    std::printf("== 1/6 exact ground-truth ESDF on the 300 x 250 x 90 metric grid\n");
    const sim::GroundTruth truth(scene);
    const DenseGrid gt = truth.evaluate(sim::metricGrid(scene));
    writeEsdfVdb(out / "gt_esdf.vdb", gt);

    std::printf(
        "== 2/6 start ngpmpc-server and ngpmpc-bridge (simulated Panda on a mock CAN bus)\n");
    const std::string bus = "mock:ngpmpc-demo-" + std::to_string(getpid());
    const fs::path port_file = out / "server.port";
    fs::remove(port_file);
    Process server(
        "server",
        {program("ngpmpc-server", NGPMPC_SERVER_PATH).string(), "--data", (out / "server").string(),
         "--listen", "127.0.0.1:0", "--port-file", port_file.string()},
        out / "logs" / "server.log");
    Process bridge("bridge", {program("ngpmpc-bridge", NGPMPC_BRIDGE_PATH).string(), "--bus", bus},
                   out / "logs" / "bridge.log");
    int port = 0;
    for (int i = 0; i < 1000 && port == 0; ++i) {
      if (server.poll() >= 0 || bridge.poll() >= 0) break;
      std::ifstream(port_file) >> port;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    for (Process* p : {&server, &bridge})
      if (p->poll() >= 0)
        throw std::runtime_error(p->label() + " exited with " + std::to_string(p->poll()) + ":\n" +
                                 tail(p->log(), 10));
    if (port == 0) throw std::runtime_error("server: no port after 20 s");
    std::printf("  server on 127.0.0.1:%d, bridge on %s\n", port, bus.c_str());

    std::printf("== 3/6 ngpmpc-robot run: wrist scan, reconstruction on the server, %d reaches\n",
                a->goals);
    std::vector<std::string> argv = {program("ngpmpc-robot", NGPMPC_ROBOT_PATH).string(),
                                     "run",
                                     "--server",
                                     "127.0.0.1:" + std::to_string(port),
                                     "--can",
                                     bus,
                                     "--camera",
                                     "sim:" + fs::absolute(a->scene).string(),
                                     "--size",
                                     a->size,
                                     "--views",
                                     std::to_string(a->views),
                                     "--iterations",
                                     std::to_string(a->iterations),
                                     "--seed",
                                     std::to_string(a->seed),
                                     "--particles",
                                     std::to_string(a->particles),
                                     "--reach-steps",
                                     std::to_string(a->reach_steps),
                                     "--out",
                                     (out / "reconstruction").string(),
                                     "--json",
                                     (out / "robot.json").string()};
    {
      sim::ControlEvalOptions co;
      std::mt19937_64 rng(a->seed * 31 + 7);
      const model::RobotModel panda = model::RobotModel::panda();
      for (int g = 0; g < a->goals; ++g) {
        const auto pose = sim::drawAdmissiblePose(truth, panda, co, rng);
        if (!pose) break;
        const Eigen::Vector3d p = pose->T_base_tcp.translation();
        const Eigen::Vector3d x = pose->T_base_tcp.linear().col(0);
        char goal[96];
        std::snprintf(goal, sizeof goal, "%.4f,%.4f,%.4f,%.4f", p.x(), p.y(), p.z(),
                      std::atan2(x.y(), x.x()));
        argv.push_back("--goal");
        argv.push_back(goal);
      }
    }
    // The Table II runs on the exact ESDF do not depend on the reconstruction: they run beside
    // the robot, at the lowest CPU priority, on what the scan's controller leaves idle.
    std::unique_ptr<Process> reference;
    const fs::path reference_json = out / "control_reference.json";
    if (a->pairs > 0) {
      fs::remove(reference_json);
      reference = std::make_unique<Process>(
          "reference",
          std::vector<std::string>{fs::read_symlink("/proc/self/exe").string(), "eval-control",
                                   fs::absolute(a->scene).string(), (out / "gt_esdf.vdb").string(),
                                   "--json", reference_json.string(), "--pairs",
                                   std::to_string(a->pairs), "--seed", std::to_string(a->seed),
                                   "--particles", std::to_string(a->particles)},
          out / "logs" / "reference.log", /*niceness=*/19);
      std::printf("  Table II's %d runs on the exact ESDF started beside the robot (nice 19)\n",
                  a->pairs);
    }
    const auto t_robot = Clock::now();
    {
      Process robot("robot", argv, out / "logs" / "robot.log");
      LogFollower follow(robot.log(), "robot ");
      while (robot.poll() < 0) {
        if (g_interrupted) throw std::runtime_error("interrupted: stopping every process");
        for (Process* p : {&server, &bridge})
          if (p->poll() >= 0)
            throw std::runtime_error(p->label() + " died (status " + std::to_string(p->poll()) +
                                     "):\n" + tail(p->log(), 10));
        follow.poll();
        std::this_thread::sleep_for(std::chrono::milliseconds(200));
      }
      follow.poll();
      if (robot.poll() != 0 && robot.poll() != 3)
        throw std::runtime_error("ngpmpc-robot run failed (status " + std::to_string(robot.poll()) +
                                 "):\n" + tail(robot.log(), 15));
    }
    const double robot_s = since(t_robot);
    const nlohmann::json run =
        readJsonFile(out / "robot.json", "ngpmpc-robot run wrote no summary");
    bridge.stop(10);
    server.stop(30);

    std::printf("== 4/6 Table I: the reconstructed ESDF against the exact ground truth\n");
    const DenseGrid esdf = readDenseGrid(out / "reconstruction" / "esdf.esdf");
    const sim::EsdfMetrics m = sim::computeEsdfMetrics(gt, esdf);
    {
      nlohmann::json j = m.toJson();
      j["scene"] = scene.name;
      j["esdf"] = "reconstruction/esdf.vdb";
      std::ofstream(out / "esdf_metrics.json") << j.dump(2) << "\n";
    }

    sim::ControlEvalResult control;
    if (a->pairs > 0) {
      std::printf("== 5/6 Table II: %d reaches on the reconstructed ESDF (simulated Panda)\n",
                  a->pairs);
      const model::RobotModel panda = model::RobotModel::panda();
      const robot::EsdfMap map(esdf);
      sim::ControlEvalOptions co;
      co.pairs = a->pairs;
      co.seed = a->seed;
      co.mppi.particles = a->particles;
      co.mppi.seed = a->seed;  // as eval-control sets it for the runs on the exact ESDF
      Progress p("reaches", a->pairs, "runs");
      control = sim::evaluateControl(truth, panda, map, nullptr, co, &p);
      p.finish();
      // The same pairs on the exact ESDF, from the run beside the robot.
      if (reference->poll() < 0) std::printf("  waiting for the runs on the exact ESDF\n");
      while (reference->poll() < 0) {
        if (g_interrupted) throw std::runtime_error("interrupted: stopping every process");
        std::this_thread::sleep_for(std::chrono::milliseconds(200));
      }
      if (reference->poll() != 0)
        throw std::runtime_error("eval-control on the exact ESDF failed (status " +
                                 std::to_string(reference->poll()) + "):\n" +
                                 tail(reference->log(), 10));
      const nlohmann::json ref =
          readJsonFile(reference_json, "eval-control on the exact ESDF wrote no summary");
      const nlohmann::json& ref_runs = ref.at("runs");
      if (ref_runs.size() != control.runs.size())
        throw std::runtime_error(reference_json.string() + ": " + std::to_string(ref_runs.size()) +
                                 " runs, expected " + std::to_string(control.runs.size()));
      for (size_t i = 0; i < ref_runs.size(); ++i) {
        // The same pair, or the two protocols drew differently.
        const Eigen::Vector3d start = control.runs[i].start.T_base_tcp.translation();
        for (int k = 0; k < 3; ++k)
          if (std::abs(ref_runs[i].at("start")[k].get<double>() - start[k]) > 1e-9)
            throw std::runtime_error(reference_json.string() + ": run " + std::to_string(i) +
                                     " starts elsewhere than the run on the reconstruction");
        control.reference_success[i] = ref_runs[i].at("success").get<bool>();
      }
      control.summarize();
      std::ofstream(out / "control_metrics.json") << control.toJson().dump(2) << "\n";
      sim::plotPaths(truth, control, out / "pictures" / "paths.png");
    }

    std::printf("== 6/6 pictures\n");
    sim::plotAccuracyCurve(m, out / "pictures" / "accuracy_curve.png");
    sim::plotSdfSlice(truth, esdf, out / "pictures" / "sdf_slice.png");
    const std::string scan_id = run["scan"]["scan_id"];
    writeContactSheet(out / "server" / "scans" / scan_id / "frames",
                      out / "pictures" / "scan_views.png");
    fs::copy_file(out / "reconstruction" / "mesh.ply", out / "mesh.ply",
                  fs::copy_options::overwrite_existing);

    int reached = 0;
    for (const auto& r : run.value("reaches", nlohmann::json::array()))
      reached += r.value("completed", false) && r.value("goal_error_cm", 1e9) < 1.0;
    const nlohmann::json& s = run["scan"];
    const nlohmann::json& rec = run["reconstruction"];
    std::printf("\n%-30s %s\n", "summary", scene.name.c_str());
    std::printf(
        "%-30s %d views, coverage %.1f %% (cells seen by >= 3 views), %d frames stored, "
        "%.0f s\n",
        "scan (wrist camera, bus)", s["views_reached"].get<int>(), s["coverage_pct"].get<double>(),
        s["frames_on_server"].get<int>(), s["seconds"].get<double>());
    std::printf("%-30s %d steps, train %.0f s, total %.0f s, train PSNR %.1f dB, %llu triangles\n",
                "reconstruction (server, CPU)", a->iterations, rec["train_s"].get<double>(),
                rec["total_s"].get<double>(), rec["train_psnr_db"].get<double>(),
                (unsigned long long)rec["mesh_triangles"].get<uint64_t>());
    std::printf(
        "%-30s collision_pct %.3f, misclassification_pct %.3f, mean_l1_cm %.3f, "
        "max_l1_cm %.3f\n",
        "Table I (reconstructed ESDF)", m.collision_pct, m.misclassification_pct, m.mean_l1_cm,
        m.max_l1_cm);
    std::printf("%-30s %d of %zu goals within 1 cm\n", "reaches over the CAN bus", reached,
                run.value("reaches", nlohmann::json::array()).size());
    if (a->pairs > 0)
      std::printf(
          "%-30s success_rate_pct %.1f, max_penetration_cm %.3f, goal_error_cm %.3f, "
          "paper_success_rate_pct %.1f (%zu pairs)\n",
          "Table II (reconstructed ESDF)", control.success_rate_pct, control.max_penetration_cm,
          control.goal_error_cm, control.paper_success_rate_pct, control.runs.size());
    std::printf("%-30s %.0f s (robot process %.0f s)\n", "time", since(t_start), robot_s);
    std::printf("%-30s %s, %s\n", "outputs", (out / "mesh.ply").c_str(),
                (out / "pictures").c_str());
  };
}

}  // namespace ngpmpc::cli
