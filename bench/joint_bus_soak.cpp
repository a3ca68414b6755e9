// Soak of the joint bus: ngpmpc-bridge as a separate process on a mock bus, this program as the
// master (the real JointBusMaster and PeriodicLoop) sending smooth commands to all seven drives
// at the control rate, and a tap endpoint that sees every frame with its send timestamp.
//
// Reports: frames lost (gaps in each state stream's alive counter, tap overruns, commands the
// bridge did not accept), the control loop's deadline misses and worst wake-up jitter, and the
// command-to-state round trip: from a command's send time to the reception of the first state
// of the same joint that the bridge sent after it.
//
//   joint_bus_soak [--minutes M] [--rate-hz R] [--rt-priority P] [--bridge PATH]
//
// With --rt-priority both the master's loop and the bridge run under SCHED_FIFO. When a drive
// disables itself (watchdog) the master counts it and enables it again, so one stall does not
// end the measurement.

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <deque>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "bench_util.h"
#include "ngpmpc/bus/joint_bus.h"
#include "ngpmpc/bus/mock_bus.h"
#include "ngpmpc/common/clock.h"
#include "ngpmpc/common/periodic_loop.h"
#include "ngpmpc/robot/joint_bus_master.h"

using namespace ngpmpc;

// Time the hypervisor gave this machine's CPUs to others (the steal column of /proc/stat).
static double stealSeconds() {
  std::ifstream in("/proc/stat");
  std::string cpu;
  double v[8] = {};
  in >> cpu;
  for (double& x : v) in >> x;
  return v[7] / double(sysconf(_SC_CLK_TCK));
}

int main(int argc, char** argv) {
  double minutes = 10, rate_hz = 50;
  int rt_priority = 0;
  std::string bridge_path = NGPMPC_BRIDGE;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--minutes"))
      minutes = std::atof(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--rate-hz"))
      rate_hz = std::atof(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--bridge"))
      bridge_path = argv[i + 1];
    else if (!std::strcmp(argv[i], "--rt-priority"))
      rt_priority = std::atoi(argv[i + 1]);
  }
  bench::printMachine("joint_bus_soak");
  std::printf("# %.1f min at %.0f Hz, states at 200 Hz, SCHED_FIFO priority %d, bridge %s\n",
              minutes, rate_hz, rt_priority, bridge_path.c_str());
  const std::string name = "soak-" + std::to_string(getpid());
  bus::MockBusControl::unlink(name);
  const std::string status = "/tmp/" + name + "-bridge.json";
  const std::vector<double> q0{0, -0.785, 0, -2.356, 0, 1.571, 0.785};
  const pid_t bridge = fork();
  if (bridge == 0) {
    execl(bridge_path.c_str(), bridge_path.c_str(), "--bus", ("mock:" + name).c_str(),
          "--status-json", status.c_str(), "--rt-priority", std::to_string(rt_priority).c_str(),
          (char*)nullptr);
    _exit(127);
  }
  auto master_bus = bus::openMockBus(name);
  auto tap = bus::openMockBus(name);
  const model::RobotModel model = model::RobotModel::panda();
  // SCHED_FIFO before any thread starts: the master's receive thread inherits it.
  if (rt_priority > 0) {
    const std::string e = ngpmpc::makeRealtime(rt_priority);
    std::printf("# master threads: %s\n", e.empty() ? "SCHED_FIFO" : e.c_str());
  }
  robot::JointBusMaster master(*master_bus, model.limits());
  master.start();
  const double steal0 = stealSeconds();

  // The tap: alive-counter gaps per state stream, and round trips.
  std::mutex mutex;
  std::deque<int64_t> pending[bus::kJoints];  // send times of commands not yet answered
  std::vector<double> round_trip_ms;
  round_trip_ms.reserve(size_t(minutes * 60 * rate_hz * bus::kJoints) + 16);
  uint64_t states = 0, lost = 0, commands_seen = 0;
  int last_counter[bus::kJoints];
  std::fill(last_counter, last_counter + bus::kJoints, -1);
  std::atomic<bool> run{true};
  std::thread tap_thread([&] {
    bus::ReceivedFrame rx;
    while (run) {
      if (tap->receive(&rx, ngpmpc::monotonicNs() + 10'000'000) != bus::ReceiveStatus::kFrame)
        continue;
      const int64_t now = ngpmpc::monotonicNs();
      const uint32_t id = rx.frame.can_id & CAN_SFF_MASK;
      std::lock_guard<std::mutex> lock(mutex);
      if (id >= bus::kJointCommandBaseId && id < bus::kJointCommandBaseId + bus::kJoints) {
        pending[id - bus::kJointCommandBaseId].push_back(rx.timestamp_ns);
        ++commands_seen;
      } else if (id >= bus::kJointStateBaseId && id < bus::kJointStateBaseId + bus::kJoints) {
        const int j = int(id - bus::kJointStateBaseId);
        const int c = rx.frame.data[1] & 0x0F;
        if (last_counter[j] >= 0) lost += (c - last_counter[j] - 1 + 15) % 15;
        last_counter[j] = c;
        ++states;
        while (!pending[j].empty() && pending[j].front() < rx.timestamp_ns) {
          round_trip_ms.push_back((now - pending[j].front()) * 1e-6);
          pending[j].pop_front();
        }
      }
    }
  });

  // Wait for the drives, enable them, then command a slow sinusoid about the start.
  while (master.health(ngpmpc::monotonicNs()) == robot::BusHealth::kWaiting)
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  master.sendRequest(bus::DriveRequest::kEnable);
  while (!master.allIn(bus::DriveState::kEnabled))
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  ngpmpc::PeriodicLoop loop(rate_hz);
  uint64_t reenabled = 0;
  int64_t last_enable = 0;
  const int64_t cycles = int64_t(minutes * 60 * rate_hz);
  int64_t k = 0;
  Eigen::VectorXd q(7), qd(7);
  uint64_t unhealthy = 0, refused = 0;
  loop.run([&](int64_t) {
    const double t = double(k) / rate_hz;
    for (int j = 0; j < 7; ++j) {
      const double w = 2 * M_PI * 0.1 * (1 + 0.1 * j), amp = 0.2;
      q[j] = q0[j] + amp * std::sin(w * t);
      qd[j] = amp * w * std::cos(w * t);
    }
    if (master.health(ngpmpc::monotonicNs()) != robot::BusHealth::kOk) ++unhealthy;
    if (!master.allIn(bus::DriveState::kEnabled) && k - last_enable > 10) {
      master.sendRequest(bus::DriveRequest::kEnable);  // a watchdog trip: count, enable again
      ++reenabled;
      last_enable = k;
    }
    if (!master.sendCommand(q, qd)) ++refused;
    return ++k < cycles;
  });
  master.sendRequest(bus::DriveRequest::kDisable);
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  run = false;
  tap_thread.join();
  master.stop();
  kill(bridge, SIGTERM);
  int st = 0;
  waitpid(bridge, &st, 0);
  nlohmann::json b;
  std::ifstream(status) >> b;
  bus::MockBusControl::unlink(name);

  const double steal = stealSeconds() - steal0;
  std::sort(round_trip_ms.begin(), round_trip_ms.end());
  auto pct = [&](double p) {
    return round_trip_ms.empty() ? NAN : round_trip_ms[size_t(p * (round_trip_ms.size() - 1))];
  };
  const ngpmpc::LoopStats& ls = loop.stats();
  const uint64_t sent = uint64_t(k) * 7;
  const uint64_t accepted = b["accepted_commands"].get<uint64_t>();
  const uint64_t ignored = b["ignored_commands"].get<uint64_t>();  // drive not enabled
  std::printf(
      "cycles %lld, commands sent %llu, seen on the tap %llu, accepted by the bridge %llu, "
      "ignored while disabled %llu, re-enables %llu\n",
      (long long)k, (unsigned long long)sent, (unsigned long long)commands_seen,
      (unsigned long long)accepted, (unsigned long long)ignored, (unsigned long long)reenabled);
  std::printf(
      "states received %llu, lost (counter gaps) %llu, tap overruns %llu, bridge crc %d "
      "sequence %d rejected %d watchdog %d\n",
      (unsigned long long)states, (unsigned long long)lost,
      (unsigned long long)tap->counters().overruns, b["crc_errors"].get<int>(),
      b["sequence_errors"].get<int>(), b["rejected_commands"].get<int>(),
      b["watchdog_trips"].get<int>());
  std::printf("frames lost: %llu\n",
              (unsigned long long)(lost + tap->counters().overruns + (sent - commands_seen) +
                                   (sent - accepted - ignored)));
  std::printf(
      "control loop: deadline misses %llu, worst jitter %.3f ms, mean jitter %.3f ms, "
      "unhealthy cycles %llu, refused %llu\n",
      (unsigned long long)ls.deadline_misses, ls.worst_jitter_ns * 1e-6, ls.mean_jitter_ns * 1e-6,
      (unsigned long long)unhealthy, (unsigned long long)refused);
  std::printf("CPU time stolen by the hypervisor during the run: %.2f s\n", steal);
  std::printf("command-to-state round trip: p50 %.3f ms, p99 %.3f ms, max %.3f ms (n=%zu)\n",
              pct(0.5), pct(0.99), pct(1.0), round_trip_ms.size());
  return 0;
}
