#include "ngpmpc/bridge/bridge.h"
#include "ngpmpc/common/clock.h"

#include <algorithm>
#include <cmath>
#include <ctime>
#include <stdexcept>

namespace ngpmpc::bridge {

using bus::DriveState;

std::string BridgeOptions::validate() const {
  auto range = [](const char* field, double v, double lo, double hi, const char* unit) {
    if (std::isfinite(v) && v >= lo && v <= hi) return std::string();
    return std::string(field) + " must be within [" + std::to_string(lo) + ", " +
           std::to_string(hi) + "] " + unit + ", got " + std::to_string(v);
  };
  for (const std::string& e :
       {range("cycle_hz", cycle_hz, 100, 10000, "Hz"),
        range("state_rate_hz", state_rate_hz, 1, cycle_hz, "Hz (at most the cycle rate)"),
        range("heartbeat_rate_hz", heartbeat_rate_hz, 0.1, 100, "Hz"),
        range("watchdog_ms", watchdog_ms, 5, 10000, "ms"),
        range("command_period_ms", command_period_ms, 1, 1000, "ms"),
        range("jump_periods", jump_periods, 1, 100, ""),
        range("jump_allowance_rad", jump_allowance_rad, 0, 1, "rad"),
        range("fault_after_failures", fault_after_failures, 1, 1000, "frames"),
        range("bandwidth_hz", bandwidth_hz, 0.5, 100, "Hz"),
        range("nominal_inertia_kg_m2", nominal_inertia_kg_m2, 0, 100, "kg m^2")})
    if (!e.empty()) return e;
  return {};
}

Bridge::Bridge(bus::CanTransport& bus, const std::vector<DriveLimits>& limits,
               const std::vector<double>& q0, const BridgeOptions& options,
               std::function<void(const std::string&)> log)
    : bus_(bus), options_(options), log_(std::move(log)) {
  if (std::string e = options.validate(); !e.empty())
    throw std::invalid_argument("bridge options: " + e);
  if (limits.size() != size_t(bus::kJoints) || q0.size() != limits.size())
    throw std::invalid_argument("bridge: the joint bus carries " + std::to_string(bus::kJoints) +
                                " joints, got " + std::to_string(limits.size()) + " limits and " +
                                std::to_string(q0.size()) + " start positions");
  for (size_t j = 0; j < limits.size(); ++j) {
    const DriveLimits& l = limits[j];
    if (!(l.lower_rad < l.upper_rad) || !(l.velocity_rad_s > 0) || !(l.acceleration_rad_s2 > 0))
      throw std::invalid_argument("bridge: joint " + std::to_string(j + 1) +
                                  " limits must have lower < upper and positive velocity and "
                                  "acceleration limits");
    if (!std::isfinite(q0[j]) || q0[j] < l.lower_rad || q0[j] > l.upper_rad)
      throw std::invalid_argument("bridge: start position of joint " + std::to_string(j + 1) +
                                  " must be within [" + std::to_string(l.lower_rad) + ", " +
                                  std::to_string(l.upper_rad) + "] rad, got " +
                                  std::to_string(q0[j]));
    joints_.emplace_back(JointDrive(l, q0[j], options.bandwidth_hz));
  }
}

void Bridge::setState(int j, DriveState s, const std::string& why) {
  Joint& jt = joints_[j];
  if (jt.state == s) return;
  log("drive " + std::to_string(j + 1) + ": " + bus::toString(jt.state) + " -> " +
      bus::toString(s) + " (" + why + ")");
  jt.state = s;
}

void Bridge::fail(int j, const std::string& why) {
  joints_[j].drive.brake();
  ++counters_.faults;
  setState(j, DriveState::kFault, why);
}

void Bridge::emergencyStop(const std::string& why) {
  ++counters_.emergency_stops;
  for (int j = 0; j < joints(); ++j) {
    joints_[j].drive.engageBrake();
    setState(j, DriveState::kEmergencyStop, why);
  }
  publishStates();  // report the stop at once
}

void Bridge::handleFrame(const can_frame& f, int64_t now) {
  if (f.can_id & (CAN_ERR_FLAG | CAN_RTR_FLAG | CAN_EFF_FLAG)) return;
  const uint32_t id = f.can_id & CAN_SFF_MASK;
  if (id == bus::kEmergencyStopId) {
    bus::EmergencyStopMsg m;
    bus::decode(f, &m);
    emergencyStop("emergency stop frame from node " + std::to_string(m.source) + ", reason " +
                  std::to_string(m.reason));
  } else if (id == bus::kClearEmergencyStopId) {
    handleClearEmergencyStop(f);
  } else if (id == bus::kDriveControlId) {
    handleControl(f);
  } else if (id >= bus::kJointCommandBaseId && id < bus::kJointCommandBaseId + bus::kJoints) {
    handleCommand(f, now);
  }
}

// The latch opens only for an intact frame carrying the key: unlike a stop (acted on even when
// corrupt), a release must be exactly what the operator sent. The alive counter is not judged
// (the operator tool is a one-shot sender), but a repeat of the same frame is ignored.
void Bridge::handleClearEmergencyStop(const can_frame& f) {
  const bus::E2eStatus s = clear_check_.check(bus::kClearEmergencyStopId, f.data);
  bus::ClearEmergencyStopMsg m;
  if (s == bus::E2eStatus::kBadCrc || !bus::decode(f, &m) || m.key != bus::kClearEmergencyStopKey) {
    ++counters_.rejected_clears;
    log("emergency stop clear rejected: " +
        std::string(s == bus::E2eStatus::kBadCrc ? "bad CRC" : "wrong key or length"));
    return;
  }
  if (s == bus::E2eStatus::kRepeated) {
    ++counters_.duplicates;
    return;
  }
  bool cleared = false;
  for (int j = 0; j < joints(); ++j) {
    Joint& jt = joints_[j];
    if (jt.state != DriveState::kEmergencyStop) continue;
    jt.drive.resumeTracking();
    jt.drive.brake();  // release the brake into holding at rest
    jt.failures = 0;
    setState(j, DriveState::kDisabled,
             "emergency stop cleared by node " + std::to_string(m.source) + ", reason " +
                 std::to_string(m.reason));
    cleared = true;
  }
  if (cleared) {
    ++counters_.emergency_stop_clears;
    publishStates();  // report the release at once
  }
}

void Bridge::handleControl(const can_frame& f) {
  const bus::E2eStatus s = control_check_.check(bus::kDriveControlId, f.data);
  if (s == bus::E2eStatus::kBadCrc || f.len != 8) {
    ++counters_.crc_errors;
    return;
  }
  if (s == bus::E2eStatus::kRepeated) {
    ++counters_.duplicates;
    return;
  }
  if (s == bus::E2eStatus::kWrongSequence) {
    // A jump of the alive counter: lost or injected frames. The checker takes the new
    // sequence from here, so a master that restarted is heard from its next frame on.
    ++counters_.sequence_errors;
    ++counters_.rejected_controls;
    log("drive control rejected: wrong alive-counter sequence");
    return;
  }
  bus::DriveControlMsg m;
  bus::decode(f, &m);
  for (int j = 0; j < joints(); ++j) {
    Joint& jt = joints_[j];
    switch (m.request[j]) {
      case bus::DriveRequest::kNone:
        break;
      case bus::DriveRequest::kEnable:
        if (jt.state == DriveState::kDisabled && !stopping_) {
          jt.drive.resumeTracking();
          jt.last_command_ns = last_cycle_ns_;  // the watchdog starts now
          jt.failures = 0;
          jt.command_check.reset();
          setState(j, DriveState::kEnabled, "enable request");
        }
        break;
      case bus::DriveRequest::kDisable:
        if (jt.state == DriveState::kEnabled) {
          jt.drive.brake();
          setState(j, DriveState::kDisabled, "disable request");
        }
        break;
      case bus::DriveRequest::kFaultReset:
        // A fault only: a latched emergency stop waits for ClearEmergencyStop.
        if (jt.state == DriveState::kFault) {
          jt.drive.resumeTracking();
          jt.drive.brake();  // release the brake into holding at rest
          jt.failures = 0;
          setState(j, DriveState::kDisabled, "fault reset");
        }
        break;
    }
  }
}

void Bridge::handleCommand(const can_frame& f, int64_t now) {
  const int j = int((f.can_id & CAN_SFF_MASK) - bus::kJointCommandBaseId);
  Joint& jt = joints_[j];
  const bus::E2eStatus s = jt.command_check.check(f.can_id & CAN_SFF_MASK, f.data);
  std::string reason;
  bus::JointCommandMsg m;
  if (s == bus::E2eStatus::kRepeated) {
    ++counters_.duplicates;
    return;
  }
  if (s == bus::E2eStatus::kBadCrc || !bus::decode(f, &m)) {
    ++counters_.crc_errors;
    reason = "bad CRC";
  } else if (s == bus::E2eStatus::kWrongSequence) {
    ++counters_.sequence_errors;
    reason = "wrong alive-counter sequence";
  } else if (jt.state != DriveState::kEnabled) {
    ++counters_.ignored_commands;
    return;
  } else {
    const DriveLimits& l = jt.drive.limits();
    const double reach =
        l.velocity_rad_s * options_.command_period_ms * 1e-3 * options_.jump_periods +
        options_.jump_allowance_rad;
    if (!std::isfinite(m.position_rad) || m.position_rad < l.lower_rad - 1e-6 ||
        m.position_rad > l.upper_rad + 1e-6)
      reason = "position outside the joint's limits";
    else if (!std::isfinite(m.velocity_rad_s) ||
             std::abs(m.velocity_rad_s) > l.velocity_rad_s + 1e-5)
      reason = "velocity beyond the joint's limit";
    else if (std::abs(m.position_rad - jt.drive.position()) > reach)
      reason = "position jumps further than the joint can travel";
    if (!reason.empty()) ++counters_.rejected_commands;
  }
  if (!reason.empty()) {
    if (++jt.failures >= options_.fault_after_failures && jt.state != DriveState::kFault &&
        jt.state != DriveState::kEmergencyStop)
      fail(j, std::to_string(jt.failures) + " rejected commands in a row, last: " + reason);
    return;
  }
  jt.failures = 0;
  jt.last_command_ns = now;
  ++counters_.accepted_commands;
  jt.drive.command(m.position_rad, m.velocity_rad_s, options_.command_period_ms * 1e-3);
}

void Bridge::cycle(int64_t now) {
  if (start_ns_ < 0) {
    start_ns_ = now;
    last_cycle_ns_ = now;
    next_state_ns_ = now;
    next_heartbeat_ns_ = now;
    for (Joint& jt : joints_) jt.last_command_ns = now;
  }
  // Drives advance by the time elapsed, in steps of at most one nominal cycle.
  const double cycle_s = 1.0 / options_.cycle_hz;
  double elapsed_s = std::clamp(double(now - last_cycle_ns_) * 1e-9, 0.0, 0.1);
  last_cycle_ns_ = now;
  const int64_t watchdog_ns = int64_t(options_.watchdog_ms * 1e6);
  for (int j = 0; j < joints(); ++j) {
    Joint& jt = joints_[j];
    if (jt.state == DriveState::kEnabled && now - jt.last_command_ns > watchdog_ns) {
      ++counters_.watchdog_trips;
      control_check_.reset();  // the master went silent: its next control frame starts anew
      jt.drive.brake();
      setState(
          j, DriveState::kDisabled,
          "watchdog: no valid command for " + std::to_string(int(options_.watchdog_ms)) + " ms");
    }
    for (double left = elapsed_s; left > 1e-6; left -= cycle_s)
      jt.drive.step(std::min(left, cycle_s));
    jt.limit_seen = jt.limit_seen || jt.drive.takeLimitActive();
  }
  if (now >= next_state_ns_) {
    publishStates();
    next_state_ns_ += int64_t(1e9 / options_.state_rate_hz);
    if (next_state_ns_ <= now) next_state_ns_ = now + int64_t(1e9 / options_.state_rate_hz);
  }
  if (now >= next_heartbeat_ns_) {
    publishHeartbeat(stopping_ ? bus::NodeState::kStopping : bus::NodeState::kRunning);
    bus::DiagnosticsMsg d;
    d.crc_errors = uint32_t(std::min<uint64_t>(counters_.crc_errors, 65535));
    d.sequence_errors = uint32_t(std::min<uint64_t>(counters_.sequence_errors, 65535));
    d.rejected_commands = uint32_t(std::min<uint64_t>(counters_.rejected_commands, 65535));
    can_frame f;
    const bool encoded = bus::encode(d, diagnostics_counter_, &f);
    diagnostics_counter_ = uint8_t((diagnostics_counter_ + 1) % bus::kCounterModulo);
    if (encoded && !bus_.send(f)) ++counters_.send_failures;
    next_heartbeat_ns_ = now + int64_t(1e9 / options_.heartbeat_rate_hz);
  }
}

void Bridge::publishStates() {
  for (int j = 0; j < joints(); ++j) {
    Joint& jt = joints_[j];
    bus::JointStateMsg m;
    m.joint = j;
    m.state = jt.state;
    m.holding = jt.state != DriveState::kEnabled || jt.drive.motion() != DriveMotion::kTracking;
    m.limit_active = jt.limit_seen;
    jt.limit_seen = false;
    m.position_rad = std::clamp(jt.drive.position(), -5.24288, 5.24287);
    m.velocity_rad_s = std::clamp(jt.drive.velocity(), -3.2768, 3.2767);
    m.torque_nm =
        std::clamp(options_.nominal_inertia_kg_m2 * jt.drive.acceleration(), -102.4, 102.35);
    can_frame f;
    uint8_t& c = state_counter_[j];
    if (bus::encode(m, c, &f)) {
      c = uint8_t((c + 1) % bus::kCounterModulo);
      if (bus_.send(f))
        ++counters_.states_sent;
      else
        ++counters_.send_failures;
    }
  }
}

void Bridge::publishHeartbeat(bus::NodeState state) {
  bus::HeartbeatMsg h;
  h.state = state;
  h.uptime_ms = uint32_t(std::max<int64_t>(0, last_cycle_ns_ - start_ns_) / 1'000'000);
  can_frame f;
  const bool encoded = bus::encode(h, /*from_bridge=*/true, heartbeat_counter_, &f);
  heartbeat_counter_ = uint8_t((heartbeat_counter_ + 1) % bus::kCounterModulo);
  if (encoded && !bus_.send(f)) ++counters_.send_failures;
}

void Bridge::run(const std::atomic<bool>& stop) {
  const int64_t period = int64_t(1e9 / options_.cycle_hz);
  int64_t next = monotonicNs();
  bus::BusState bus_state = bus_.state();
  auto loop_until = [&](const std::function<bool()>& done) {
    while (!done()) {
      next += period;
      bus::ReceivedFrame rx;
      // Everything queued is handled before the cycle (after a stall of this process the
      // watchdog must see the commands that did arrive), but at most a bus-second's worth of
      // frames so that a flood cannot starve the drives' cycle.
      for (int n = 0; n < 8192; ++n) {
        const bus::ReceiveStatus s = bus_.receive(&rx, next);
        if (s == bus::ReceiveStatus::kFrame) {
          // The watchdog's time is this process's own monotonic clock at reception, never the
          // transport's timestamp (the kernel's is realtime-derived: a clock step would
          // stretch or shorten the watchdog).
          handleFrame(rx.frame, monotonicNs());
        } else if (s == bus::ReceiveStatus::kErrorFrame) {
          if (bus_.state() != bus_state) {
            log(std::string("bus ") + bus_.name() + ": " + bus::toString(bus_state) + " -> " +
                bus::toString(bus_.state()));
            bus_state = bus_.state();
          }
        } else if (s == bus::ReceiveStatus::kFailed) {
          timespec ts{0, 1'000'000};
          nanosleep(&ts, nullptr);
          break;
        } else {
          break;  // timeout: nothing more before the next cycle (or, when late, nothing queued)
        }
      }
      const int64_t now = monotonicNs();
      cycle(now);
      if (now > next + 10 * period) next = now;  // fell far behind: do not try to catch up
    }
  };
  loop_until([&] { return stop.load(); });
  // Graceful stop: every drive to rest (no new commands accepted), final states out.
  stopping_ = true;
  for (int j = 0; j < joints(); ++j) {
    joints_[j].drive.brake();
    if (joints_[j].state == DriveState::kEnabled)
      setState(j, DriveState::kDisabled, "bridge stopping");
  }
  const int64_t give_up = monotonicNs() + 2'000'000'000;
  loop_until([&] {
    bool rest = true;
    for (const Joint& jt : joints_) rest = rest && jt.drive.atRest();
    return rest || monotonicNs() > give_up;
  });
  publishStates();
  publishHeartbeat(bus::NodeState::kStopping);
  log("bridge stopped: every drive at rest");
}

}  // namespace ngpmpc::bridge
