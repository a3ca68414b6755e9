#include "ngpmpc/robot/bus_reach.h"
#include "ngpmpc/common/clock.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <mutex>
#include <stdexcept>
#include <thread>

namespace ngpmpc::robot {
namespace {

using bus::DriveRequest;
using bus::DriveState;

// Events from the control thread: codes into a preallocated single-producer ring.
enum class Code {
  kStale,
  kDriveFault,
  kDisabled,
  kEmergencyStop,
  kRecovering,
  kResumed,
  kRefused,
};
struct RawEvent {
  int64_t t_ns;
  Code code;
};

class EventRing {
 public:
  void push(int64_t t, Code c) {  // control thread only
    const uint64_t w = write_.load(std::memory_order_relaxed);
    if (w - read_.load(std::memory_order_acquire) >= ring_.size()) return;  // full: drop
    ring_[w % ring_.size()] = {t, c};
    write_.store(w + 1, std::memory_order_release);
  }
  bool pop(RawEvent* e) {  // reader thread only
    const uint64_t r = read_.load(std::memory_order_relaxed);
    if (r == write_.load(std::memory_order_acquire)) return false;
    *e = ring_[r % ring_.size()];
    read_.store(r + 1, std::memory_order_release);
    return true;
  }

 private:
  std::array<RawEvent, 256> ring_{};
  std::atomic<uint64_t> write_{0}, read_{0};
};

const char* describe(Code c) {
  switch (c) {
    case Code::kStale:
      return "joint states stale: stopped commanding motion, drives disabled";
    case Code::kDriveFault:
      return "a drive reports a fault: stopped commanding motion";
    case Code::kDisabled:
      return "a drive disabled itself (its watchdog, or the bridge stopping): stopped commanding "
             "motion";
    case Code::kEmergencyStop:
      return "emergency stop: holding; it is never cleared automatically";
    case Code::kRecovering:
      return "states fresh again: resetting faults and enabling the drives";
    case Code::kResumed:
      return "drives enabled: motion resumed";
    case Code::kRefused:
      return "a command failed its finite/limit check and was not sent";
  }
  return "?";
}

bool anyIn(const JointBusStates& s, DriveState d) {
  for (DriveState x : s.state)
    if (x == d) return true;
  return false;
}

bool allIn(const JointBusStates& s, DriveState d) {
  for (DriveState x : s.state)
    if (x != d) return false;
  return true;
}

}  // namespace

std::string BusReachOptions::validate() const {
  auto range = [](const char* f, double v, double lo, double hi, const char* unit) {
    if (std::isfinite(v) && v >= lo && v <= hi) return std::string();
    return std::string(f) + " must be within [" + std::to_string(lo) + ", " + std::to_string(hi) +
           "] " + unit + ", got " + std::to_string(v);
  };
  for (const std::string& e :
       {range("rate_hz", rate_hz, 1, 1000, "Hz"), range("steps", steps, 1, 1e7, ""),
        range("timeout_s", timeout_s, 0.1, 1e6, "s"),
        range("startup_timeout_s", startup_timeout_s, 0.1, 600, "s"),
        range("stale_ms", stale_ms, 5, 10000, "ms"),
        range("recover_ms", recover_ms, 0, 60000, "ms"), range("safe_z_m", safe_z_m, -10, 10, "m"),
        range("rt_priority", rt_priority, 0, 99, ""), range("arrive_m", arrive_m, 0, 1, "m"),
        range("arrive_deg", arrive_deg, 0, 180, "deg"),
        range("arrive_hold_steps", arrive_hold_steps, 1, 1000, "")})
    if (!e.empty()) return e;
  return {};
}

BusReachResult runBusReach(bus::CanTransport& bus, const model::RobotModel& model,
                           const EsdfMap& map, const MppiOptions& mppi_in,
                           const Eigen::Isometry3d& T_goal, const BusReachOptions& o,
                           const std::atomic<bool>& stop,
                           const std::function<void(const BusReachEvent&)>& on_event) {
  if (std::string e = o.validate(); !e.empty()) throw std::invalid_argument("reach: " + e);
  BusReachResult result;
  std::mutex events_mutex;
  auto event = [&](int64_t t, const std::string& what) {
    std::lock_guard<std::mutex> lock(events_mutex);
    result.events.push_back({t, what});
    if (on_event) on_event(result.events.back());
  };
  // Real-time first, so that every thread started from here (the master's receive thread, the
  // control thread) inherits SCHED_FIFO: the control thread shares the state lock with the
  // receive thread and must never wait behind it while a lower-priority task runs.
  std::string rt_error;
  if (o.rt_priority > 0) rt_error = makeRealtime(o.rt_priority);
  JointBusMasterOptions mo;
  mo.stale_ms = o.stale_ms;
  JointBusMaster master(bus, model.limits(), mo,
                        [&](const std::string& line) { event(monotonicNs(), line); });
  master.start();
  const int64_t t_start = monotonicNs();
  const int64_t startup_deadline = t_start + int64_t(o.startup_timeout_s * 1e9);
  auto wait = [&](const std::function<bool()>& done) {
    while (!done() && monotonicNs() < startup_deadline && !stop.load())
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    return done();
  };
  if (!wait([&] { return master.health(monotonicNs()) != BusHealth::kWaiting; }))
    throw std::runtime_error("no state from every drive on " + bus.name() + " within " +
                             std::to_string(o.startup_timeout_s) + " s: is ngpmpc-bridge running?");
  // Plan while the drives still hold (planning can take longer than their watchdog).
  JointBusStates st;
  master.latest(&st);
  // A latched emergency stop is released only by the operator (clear-estop), never by a reach.
  const auto refuseIfLatched = [&](const JointBusStates& now_st) {
    if (anyIn(now_st, DriveState::kEmergencyStop))
      throw std::runtime_error(
          "the drives on " + bus.name() +
          " are in a latched emergency stop; once the cell is safe, release it with "
          "`ngpmpc-robot clear-estop --bus " +
          bus.name() + " --reason TEXT`");
  };
  refuseIfLatched(st);
  Eigen::VectorXd q = st.q, qd = st.qd;
  MppiOptions mppi = mppi_in;
  mppi.dt_s = 1.0 / o.rate_hz;
  ReachController reach(model, map, mppi);
  if (o.q_goal.size() != 0 && o.q_goal.size() != model.dof())
    throw std::invalid_argument("reach: q_goal has " + std::to_string(o.q_goal.size()) +
                                " joints, the arm " + std::to_string(model.dof()));
  reach.plan(q, T_goal, o.safe_z_m, o.guidance, o.seed, o.q_goal);
  result.guided = reach.guided();
  event(monotonicNs(),
        std::string("planned: ") +
            (reach.guided()
                 ? std::string("guided through lift, travel and descend")
                 : "straight to the goal" + (reach.guideFailure().empty()
                                                 ? std::string()
                                                 : " (no guide: " + reach.guideFailure() + ")")));
  // Starting a reach is the operator's act: drive faults are reset here.
  if (anyIn(st, DriveState::kFault)) master.sendRequest(DriveRequest::kFaultReset);
  master.sendRequest(DriveRequest::kEnable);
  int64_t last_enable = monotonicNs();
  if (!wait([&] {
        if (monotonicNs() - last_enable > 40'000'000) {
          // Requests again (the bridge drops a control frame outside its counter window, as
          // the first one of a restarted master can be): after two control periods, as every
          // move of a scan starts a master and waited 200 ms here before.
          JointBusStates now_st;
          master.latest(&now_st);
          refuseIfLatched(now_st);
          if (anyIn(now_st, DriveState::kFault)) master.sendRequest(DriveRequest::kFaultReset);
          master.sendRequest(DriveRequest::kEnable);
          last_enable = monotonicNs();
        }
        return master.allIn(DriveState::kEnabled);
      }))
    throw std::runtime_error("the drives on " + bus.name() + " did not enable within " +
                             std::to_string(o.startup_timeout_s) + " s");
  event(monotonicNs(), "drives enabled: moving");
  if (o.rt_priority > 0)
    event(monotonicNs(), rt_error.empty() ? "control and receive threads under SCHED_FIFO"
                                          : "not real-time (" + rt_error + "); running anyway");

  // The control loop, on its own thread.
  enum class Mode { kRunning, kStopped, kEnabling } mode = Mode::kRunning;
  EventRing ring;
  JointCommand cmd{Eigen::VectorXd(model.dof()), Eigen::VectorXd(model.dof())};
  const int64_t t_end = t_start + int64_t(o.timeout_s * 1e9);
  int64_t fresh_since = 0, enable_sent = 0, last_heartbeat = 0;
  bool estop_reported = false;
  std::atomic<bool> loop_done{false};
  // Arrival (o.arrive_m): the tool's pose from the carried-forward state, into link poses sized
  // here so that the loop does not allocate.
  std::vector<Eigen::Isometry3d> link_poses;
  model.linkPoses(q, &link_poses);
  const double arrive_cos = std::cos(o.arrive_deg * M_PI / 360.0);  // of half the angle
  int arrived_for = 0;
  auto atGoal = [&](const Eigen::VectorXd& q_now) {
    model.linkPoses(q_now, &link_poses);
    const Eigen::Isometry3d& T = link_poses.back();
    if ((T.translation() - T_goal.translation()).norm() > o.arrive_m) return false;
    if (o.arrive_deg <= 0) return true;
    // |w| of the relative rotation's quaternion is the cosine of half its angle.
    return std::abs(Eigen::Quaterniond(T.linear().transpose() * T_goal.linear()).w()) >= arrive_cos;
  };
  PeriodicLoop loop(o.rate_hz);
  std::thread control([&] {
    loop.run([&](int64_t now) {
      if (now - last_heartbeat >= 100'000'000) {
        master.sendHeartbeat(
            mode == Mode::kRunning ? bus::NodeState::kRunning : bus::NodeState::kFault,
            uint32_t((now - t_start) / 1'000'000));
        last_heartbeat = now;
      }
      if (stop.load() || now > t_end) return false;
      const BusHealth h = master.health(monotonicNs());
      master.latest(&st);
      switch (mode) {
        case Mode::kRunning: {
          // Also when a drive left the enabled state by itself (its watchdog, the bridge
          // stopping): commands would be ignored, so go through the recovery path.
          const bool all_enabled = allIn(st, DriveState::kEnabled);
          if (h != BusHealth::kOk || !all_enabled) {
            master.sendRequest(DriveRequest::kDisable);
            mode = Mode::kStopped;
            fresh_since = 0;
            ++result.interruptions;
            ring.push(now, h == BusHealth::kDriveFault ? Code::kDriveFault
                           : h == BusHealth::kOk       ? Code::kDisabled
                                                       : Code::kStale);
            return true;
          }
          // Each state is up to one state period old: carry it forward to now.
          q = st.q;
          qd = st.qd;
          const int64_t t_now = monotonicNs();
          for (int j = 0; j < bus::kJoints; ++j)
            q[j] += qd[j] * std::clamp(double(t_now - st.received_ns[j]) * 1e-9, 0.0, 0.02);
          if (reach.step(q, qd, &cmd) != ControlStatus::kOk) ++result.hold_steps;
          // The link may have been lost while the controller computed: look again first.
          if (master.health(monotonicNs()) != BusHealth::kOk) return true;
          if (!master.sendCommand(cmd.q, cmd.qd)) {
            ++result.refused_commands;
            ring.push(now, Code::kRefused);
          }
          ++result.steps;
          if (o.arrive_m > 0) {
            arrived_for = atGoal(q) ? arrived_for + 1 : 0;
            if (arrived_for >= o.arrive_hold_steps) {
              result.arrived = true;
              return false;
            }
          }
          return result.steps < o.steps;
        }
        case Mode::kStopped: {
          if (h == BusHealth::kStale || h == BusHealth::kWaiting) {
            fresh_since = 0;
            return true;
          }
          if (anyIn(st, DriveState::kEmergencyStop)) {
            if (!estop_reported) ring.push(now, Code::kEmergencyStop);
            estop_reported = true;
            return true;
          }
          estop_reported = false;
          if (!o.auto_recover) return true;
          if (fresh_since == 0) fresh_since = now;
          if (now - fresh_since < int64_t(o.recover_ms * 1e6)) return true;
          if (h == BusHealth::kDriveFault) master.sendRequest(DriveRequest::kFaultReset);
          master.sendRequest(DriveRequest::kEnable);
          enable_sent = now;
          mode = Mode::kEnabling;
          ring.push(now, Code::kRecovering);
          return true;
        }
        case Mode::kEnabling: {
          if (h == BusHealth::kStale || anyIn(st, DriveState::kEmergencyStop)) {
            mode = Mode::kStopped;
            fresh_since = 0;
            return true;
          }
          if (allIn(st, DriveState::kEnabled)) {
            reach.restart();
            mode = Mode::kRunning;
            ring.push(now, Code::kResumed);
          } else if (now - enable_sent > 200'000'000) {
            if (h == BusHealth::kDriveFault) master.sendRequest(DriveRequest::kFaultReset);
            master.sendRequest(DriveRequest::kEnable);
            enable_sent = now;
          }
          return true;
        }
      }
      return true;
    });
    loop_done = true;
  });
  RawEvent raw;
  while (!loop_done.load()) {
    while (ring.pop(&raw)) event(raw.t_ns, describe(raw.code));
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  control.join();
  while (ring.pop(&raw)) event(raw.t_ns, describe(raw.code));
  result.completed = result.arrived || result.steps >= o.steps;
  if (!result.completed)
    result.stop_reason = stop.load() ? "stopped by signal" : "timeout before all steps were done";
  // Done: the drives brake to rest and hold.
  master.sendRequest(DriveRequest::kDisable);
  const int64_t settle = monotonicNs() + 1'000'000'000;
  while (monotonicNs() < settle) {
    master.latest(&st);
    bool rest = master.health(monotonicNs()) != BusHealth::kStale;
    for (int j = 0; j < bus::kJoints; ++j)
      rest = rest && st.holding[j] && std::abs(st.qd[j]) < 1e-3;
    if (rest) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  master.latest(&st);
  master.stop();
  result.q_final = st.q;
  const Eigen::Isometry3d T_final = model.tipPose(result.q_final);
  result.tcp_final = T_final.translation();
  result.goal_error_m = (result.tcp_final - T_goal.translation()).norm();
  result.goal_error_deg =
      Eigen::AngleAxisd(T_final.linear().transpose() * T_goal.linear()).angle() * 180 / M_PI;
  result.loop = loop.stats();
  result.bus = master.counters();
  return result;
}

int clearEmergencyStop(bus::CanTransport& bus, const model::JointLimits& limits, uint8_t reason,
                       double timeout_s, const std::function<void(const std::string&)>& log) {
  if (!(timeout_s > 0 && timeout_s <= 600))
    throw std::invalid_argument("clear-estop: timeout_s must be in (0, 600]");
  JointBusMaster master(bus, limits, {}, log);
  master.start();
  const int64_t deadline = monotonicNs() + int64_t(timeout_s * 1e9);
  while (master.health(monotonicNs()) == BusHealth::kWaiting && monotonicNs() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  if (master.health(monotonicNs()) == BusHealth::kWaiting)
    throw std::runtime_error("no state from every drive on " + bus.name() + " within " +
                             std::to_string(timeout_s) + " s: is ngpmpc-bridge running?");
  JointBusStates st;
  master.latest(&st);
  int latched = 0;
  for (int j = 0; j < bus::kJoints; ++j) latched += st.state[j] == DriveState::kEmergencyStop;
  if (latched == 0) return 0;
  int64_t last_sent = 0;
  while (monotonicNs() < deadline) {
    master.latest(&st);
    if (!anyIn(st, DriveState::kEmergencyStop)) return latched;
    if (monotonicNs() - last_sent > 200'000'000) {
      master.sendClearEmergencyStop(reason);
      last_sent = monotonicNs();
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  throw std::runtime_error("the drives on " + bus.name() + " still report an emergency stop " +
                           std::to_string(timeout_s) +
                           " s after the release was sent (is a stop still being sent?)");
}

}  // namespace ngpmpc::robot
