// ngpmpc-robot: the robot-side program. `reach` moves the arm to a tool pose over the joint
// bus with the MPPI controller on an ESDF map; `reconstruct` sends a scan to ngpmpc-server and
// fetches its ESDF and mesh.

#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <csignal>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "ngpmpc/bus/can_transport.h"
#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/common/number_list.h"
#include "ngpmpc/robot/bus_reach.h"
#include "ngpmpc/robot/esdf_map.h"
#include "remote_reconstruct.h"

namespace {

std::atomic<bool> g_stop{false};
void onSignal(int) { g_stop = true; }

nlohmann::json toJson(const ngpmpc::robot::BusReachResult& r) {
  nlohmann::json events = nlohmann::json::array();
  for (const auto& e : r.events) events.push_back({{"t_mono_ns", e.t_ns}, {"what", e.what}});
  std::vector<double> q(r.q_final.data(), r.q_final.data() + r.q_final.size());
  return {{"completed", r.completed},
          {"arrived", r.arrived},
          {"stop_reason", r.stop_reason},
          {"q_final_rad", q},
          {"tcp_final_m", {r.tcp_final.x(), r.tcp_final.y(), r.tcp_final.z()}},
          {"goal_error_cm", 100 * r.goal_error_m},
          {"guided", r.guided},
          {"steps", r.steps},
          {"hold_steps", r.hold_steps},
          {"interruptions", r.interruptions},
          {"refused_commands", r.refused_commands},
          {"loop",
           {{"cycles", r.loop.cycles},
            {"deadline_misses", r.loop.deadline_misses},
            {"worst_jitter_ms", r.loop.worst_jitter_ns * 1e-6},
            {"mean_jitter_ms", r.loop.mean_jitter_ns * 1e-6},
            {"worst_compute_ms", r.loop.worst_compute_ns * 1e-6}}},
          {"bus",
           {{"states", r.bus.states},
            {"crc_errors", r.bus.crc_errors},
            {"sequence_errors", r.bus.sequence_errors},
            {"duplicates", r.bus.duplicates},
            {"commands_sent", r.bus.commands_sent},
            {"commands_refused", r.bus.commands_refused},
            {"send_failures", r.bus.send_failures},
            {"stale_events", r.bus.stale_events},
            {"last_stale_detected_ns", r.bus.last_stale_detected_ns},
            {"last_stale_due_ns", r.bus.last_stale_due_ns}}},
          {"events", events}};
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "ngpmpc-robot: the robot side of ngpmpc (controller, joint-bus master, server client)"};
  app.require_subcommand(1);
  CLI::App* reach = app.add_subcommand("reach", "move the tool to a pose over the joint bus");
  const auto run_reconstruct = ngpmpc::robot::addRemoteReconstructCommand(app);
  const auto run_server_info = ngpmpc::robot::addServerInfoCommand(app);
  const auto run_scan = ngpmpc::robot::addScanCommands(app);
  const auto run_calibrate = ngpmpc::robot::addCalibrateCommand(app);
  std::string bus_spec, esdf, goal_text, json_out;
  ngpmpc::robot::BusReachOptions o;
  double safe_z = NAN;
  bool no_guidance = false, no_recover = false;
  reach->add_option("--bus", bus_spec, "socketcan:IFNAME or mock:NAME")->required();
  reach->add_option("--esdf", esdf, "the controller's map (.vdb or dense .esdf)")
      ->check(CLI::ExistingFile);
  std::string job;
  ngpmpc::robot::ServerArgs server;
  server.add(reach);
  reach->add_option("--job", job, "download the map of this job from --server instead of --esdf");
  reach->add_option("--goal", goal_text, "tool position x,y,z (m, base frame) and yaw (rad)")
      ->required();
  reach->add_option("--steps", o.steps, "control steps while moving, at most")
      ->capture_default_str();
  double arrive_mm = 0;
  reach
      ->add_option("--arrive-mm", arrive_mm,
                   "end once the tool stays this close to the goal (0: all steps)")
      ->check(CLI::Range(0.0, 100.0))
      ->capture_default_str();
  reach
      ->add_option("--arrive-deg", o.arrive_deg,
                   "... and its rotation within this angle (0: not checked)")
      ->check(CLI::Range(0.0, 180.0))
      ->capture_default_str();
  reach->add_option("--rate-hz", o.rate_hz, "control rate")->capture_default_str();
  reach->add_option("--stale-ms", o.stale_ms, "joint states older than this stop motion")
      ->capture_default_str();
  reach->add_option("--recover-ms", o.recover_ms, "fresh states this long before re-enabling")
      ->capture_default_str();
  reach->add_option("--timeout-s", o.timeout_s, "give up after this long")->capture_default_str();
  reach->add_option("--safe-z", safe_z, "travel height of the guide (default: map top + 0.12 m)");
  reach->add_option("--seed", o.seed, "controller seed")->capture_default_str();
  ngpmpc::robot::MppiOptions mppi;
  reach->add_option("--particles", mppi.particles, "MPPI rollouts per step")
      ->capture_default_str()
      ->check(CLI::Range(8, 100000));
  reach->add_option("--rt-priority", o.rt_priority, "SCHED_FIFO priority, 0 = none")
      ->capture_default_str();
  reach->add_flag("--no-guidance", no_guidance, "MPPI straight for the goal");
  reach->add_flag("--no-auto-recover", no_recover, "stay stopped after a fault");
  reach->add_option("--json", json_out, "write the result here");
  CLI::App* clear = app.add_subcommand(
      "clear-estop",
      "release a latched emergency stop (the operator's act, once the cell is safe; a reach "
      "never does it)");
  std::string clear_bus, clear_reason;
  int clear_code = 1;
  double clear_timeout_s = 5;
  clear->add_option("--bus", clear_bus, "socketcan:IFNAME or mock:NAME")->required();
  clear->add_option("--reason", clear_reason, "why it is safe to release (logged)")->required();
  clear->add_option("--reason-code", clear_code, "code sent on the bus and logged by the bridge")
      ->check(CLI::Range(0, 255))
      ->capture_default_str();
  clear->add_option("--timeout-s", clear_timeout_s, "give up after this long")
      ->check(CLI::Range(0.1, 600.0))
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %l ngpmpc-robot %v");
  if (*clear) {
    try {
      if (clear_reason.find_first_not_of(" \t") == std::string::npos)
        throw std::invalid_argument("--reason: must say why it is safe to release the stop");
      auto bus = ngpmpc::bus::openTransport(clear_bus);
      spdlog::warn("event=clear_estop_requested bus={} reason_code={} reason=\"{}\" user={}",
                   bus->name(), clear_code, clear_reason,
                   std::getenv("USER") ? std::getenv("USER") : "?");
      const int latched = ngpmpc::robot::clearEmergencyStop(
          *bus, ngpmpc::model::RobotModel::panda().limits(), uint8_t(clear_code), clear_timeout_s,
          [](const std::string& line) { spdlog::info("{}", line); });
      if (latched == 0)
        spdlog::info("event=clear_estop_not_latched bus={}: no drive was in an emergency stop",
                     bus->name());
      else
        spdlog::warn(
            "event=clear_estop_done bus={} drives={} reason=\"{}\": drives are "
            "disabled and holding; a reach enables them",
            bus->name(), latched, clear_reason);
      return 0;
    } catch (const std::exception& e) {
      std::fprintf(stderr, "ngpmpc-robot clear-estop: %s\n", e.what());
      return 1;
    }
  }
  try {
    if (const int rc = run_reconstruct(); rc >= 0) return rc;
    if (const int rc = run_server_info(); rc >= 0) return rc;
    if (const int rc = run_scan(); rc >= 0) return rc;
    if (const int rc = run_calibrate(); rc >= 0) return rc;
    const std::vector<double> g = ngpmpc::parseNumberList(goal_text, "--goal");
    if (g.size() != 3 && g.size() != 4)
      throw std::invalid_argument("--goal: expected x,y,z or x,y,z,yaw, got " +
                                  std::to_string(g.size()) + " numbers");
    const Eigen::Isometry3d goal =
        ngpmpc::robot::gripperDownPose({g[0], g[1], g[2]}, g.size() == 4 ? g[3] : 0.0);
    if (esdf.empty() == job.empty())
      throw std::invalid_argument("reach: give either --esdf FILE or --server HOST:PORT --job ID");
    ngpmpc::DenseGrid grid;
    if (!job.empty()) {
      ngpmpc::robot::ReconstructionClient client(server.resolve());
      grid = client.fetchEsdf(job);  // checksum verified
      spdlog::info("map of {} downloaded from {}: {} x {} x {}", job, server.client.target,
                   grid.spec().dims.x(), grid.spec().dims.y(), grid.spec().dims.z());
    } else {
      const std::string ext = std::filesystem::path(esdf).extension();
      grid = ext == ".vdb" ? ngpmpc::readEsdfVdb(esdf) : ngpmpc::readEsdf(esdf);
    }
    const ngpmpc::robot::EsdfMap map(grid);
    if (!map.valid())
      throw std::runtime_error("--esdf " + esdf + ": the map is empty or holds non-finite values");
    o.safe_z_m = std::isfinite(safe_z) ? safe_z : map.topZ() + 0.12;
    o.arrive_m = arrive_mm / 1000;
    o.guidance = !no_guidance;
    o.auto_recover = !no_recover;
    const ngpmpc::model::RobotModel model = ngpmpc::model::RobotModel::panda();
    auto bus = ngpmpc::bus::openTransport(bus_spec);
    std::signal(SIGTERM, onSignal);
    std::signal(SIGINT, onSignal);
    spdlog::info("bus={} goal={},{},{} steps={} rate_hz={} started", bus->name(), g[0], g[1], g[2],
                 o.steps, o.rate_hz);
    const auto result = ngpmpc::robot::runBusReach(
        *bus, model, map, mppi, goal, o, g_stop, [](const ngpmpc::robot::BusReachEvent& e) {
          spdlog::info("t_mono_ns={} event=\"{}\"", e.t_ns, e.what);
        });
    spdlog::info(
        "completed={} goal_error_cm={:.3f} steps={} interruptions={} deadline_misses={} "
        "worst_jitter_ms={:.3f} state_crc_errors={}",
        result.completed, 100 * result.goal_error_m, result.steps, result.interruptions,
        result.loop.deadline_misses, result.loop.worst_jitter_ns * 1e-6, result.bus.crc_errors);
    if (!json_out.empty()) std::ofstream(json_out) << toJson(result).dump(2) << "\n";
    return result.completed ? 0 : 3;
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    std::fprintf(stderr, "ngpmpc-robot: error: %s\n", e.what());
    return 1;
  }
}
