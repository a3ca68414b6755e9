// ngpmpc-bridge: the drive side of the joint bus. On a real robot it stands where the drive
// firmware is; in simulation it is the arm: seven simulated drives behind the bus protocol of
// proto/joint_bus.dbc. Runs until SIGTERM or SIGINT, then brings every drive to rest and exits.

#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <csignal>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "ngpmpc/bridge/bridge.h"
#include "ngpmpc/bus/mock_bus.h"
#include "ngpmpc/common/number_list.h"
#include "ngpmpc/common/periodic_loop.h"
#include "ngpmpc/model/robot_model.h"

namespace {

std::atomic<bool> g_stop{false};
void onSignal(int) { g_stop = true; }

// "drop=0.01,corrupt=0.01,duplicate=0,delay_ms=0"
ngpmpc::bus::MockBusFaults parseFaults(const std::string& text) {
  ngpmpc::bus::MockBusFaults f;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    const size_t eq = item.find('=');
    const std::string key = item.substr(0, eq);
    if (eq == std::string::npos)
      throw std::invalid_argument("--fault: expected key=value, got '" + item + "'");
    const double v = ngpmpc::parseNumberList(item.substr(eq + 1), "--fault").at(0);
    if (key == "drop")
      f.drop_rate = v;
    else if (key == "corrupt")
      f.corrupt_rate = v;
    else if (key == "duplicate")
      f.duplicate_rate = v;
    else if (key == "delay_ms")
      f.delay_ms = v;
    else
      throw std::invalid_argument("--fault: unknown key '" + key +
                                  "' (drop, corrupt, duplicate, delay_ms)");
  }
  if (std::string e = f.validate(); !e.empty()) throw std::invalid_argument("--fault: " + e);
  return f;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "ngpmpc-bridge: the drive side of the joint bus (seven simulated drives behind "
      "proto/joint_bus.dbc)"};
  std::string bus_spec, urdf, config, q0_text, status_json, faults;
  ngpmpc::bridge::BridgeOptions o;
  app.add_option("--bus", bus_spec, "socketcan:IFNAME or mock:NAME")->required();
  app.add_option("--urdf", urdf, "robot URDF (default: the bundled Panda)");
  app.add_option("--config", config, "robot YAML beside the URDF (with --urdf)");
  app.add_option("--q0", q0_text, "start positions, rad, comma-separated (default: ready pose)");
  app.add_option("--state-rate-hz", o.state_rate_hz, "joint state frames per drive per second")
      ->capture_default_str();
  app.add_option("--watchdog-ms", o.watchdog_ms, "hold after this long without a valid command")
      ->capture_default_str();
  app.add_option("--command-period-ms", o.command_period_ms, "the master's control period")
      ->capture_default_str();
  app.add_option("--fault-after", o.fault_after_failures,
                 "rejected commands in a row that fault a drive")
      ->capture_default_str();
  app.add_option("--fault", faults,
                 "mock bus only: inject faults on the whole bus, e.g. drop=0.01,corrupt=0.01");
  app.add_option("--status-json", status_json, "write counters and final states here at exit");
  int rt_priority = 0;
  app.add_option("--rt-priority", rt_priority, "SCHED_FIFO priority of the drive loop, 0 = none")
      ->check(CLI::Range(0, 99));
  CLI11_PARSE(app, argc, argv);
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %l ngpmpc-bridge %v");
  try {
    const ngpmpc::model::RobotModel model = urdf.empty()
                                                ? ngpmpc::model::RobotModel::panda()
                                                : ngpmpc::model::RobotModel::load(urdf, config);
    const auto& lim = model.limits();
    const std::vector<ngpmpc::bridge::DriveLimits> limits =
        ngpmpc::bridge::driveLimits(lim.lower, lim.upper, lim.velocity, lim.acceleration);
    std::vector<double> q0 = q0_text.empty()
                                 ? std::vector<double>{0, -0.785, 0, -2.356, 0, 1.571, 0.785}
                                 : ngpmpc::parseNumberList(q0_text, "--q0");
    auto bus = ngpmpc::bus::openTransport(bus_spec);
    if (!faults.empty()) {
      if (bus_spec.rfind("mock:", 0) != 0)
        throw std::invalid_argument("--fault works on a mock:NAME bus only");
      ngpmpc::bus::MockBusControl(bus_spec.substr(5)).setFaults(parseFaults(faults));
    }
    ngpmpc::bridge::Bridge bridge(*bus, limits, q0, o,
                                  [](const std::string& line) { spdlog::info("{}", line); });
    std::signal(SIGTERM, onSignal);
    std::signal(SIGINT, onSignal);
    spdlog::info("bus={} joints={} state_rate_hz={} watchdog_ms={} started", bus->name(),
                 bridge.joints(), o.state_rate_hz, o.watchdog_ms);
    if (rt_priority > 0) {
      const std::string e = ngpmpc::makeRealtime(rt_priority);
      if (e.empty())
        spdlog::info("drive loop under SCHED_FIFO priority {}", rt_priority);
      else
        spdlog::warn("not real-time ({}); running anyway", e);
    }
    bridge.run(g_stop);
    const auto& c = bridge.counters();
    spdlog::info(
        "crc_errors={} sequence_errors={} duplicates={} rejected_commands={} "
        "rejected_controls={} ignored_commands={} accepted_commands={} watchdog_trips={} "
        "faults={} emergency_stops={} emergency_stop_clears={} rejected_clears={} states_sent={} "
        "send_failures={} exit",
        c.crc_errors, c.sequence_errors, c.duplicates, c.rejected_commands, c.rejected_controls,
        c.ignored_commands, c.accepted_commands, c.watchdog_trips, c.faults, c.emergency_stops,
        c.emergency_stop_clears, c.rejected_clears, c.states_sent, c.send_failures);
    if (!status_json.empty()) {
      nlohmann::json j = {{"crc_errors", c.crc_errors},
                          {"sequence_errors", c.sequence_errors},
                          {"duplicates", c.duplicates},
                          {"rejected_commands", c.rejected_commands},
                          {"rejected_controls", c.rejected_controls},
                          {"ignored_commands", c.ignored_commands},
                          {"accepted_commands", c.accepted_commands},
                          {"watchdog_trips", c.watchdog_trips},
                          {"faults", c.faults},
                          {"emergency_stops", c.emergency_stops},
                          {"emergency_stop_clears", c.emergency_stop_clears},
                          {"rejected_clears", c.rejected_clears},
                          {"states_sent", c.states_sent}};
      for (int k = 0; k < bridge.joints(); ++k)
        j["positions_rad"].push_back(bridge.drive(k).position());
      std::ofstream(status_json) << j.dump(2) << "\n";
    }
    return 0;
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    std::fprintf(stderr, "ngpmpc-bridge: error: %s\n", e.what());
    return 1;
  }
}
