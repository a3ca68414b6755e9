#pragma once
// The drive side of the joint bus: seven drive state machines in the manner of CiA 402
// (disabled, enabled, fault, and a latched emergency stop), each with a simulated JointDrive.
//
// - Commands are accepted only when their E2E check passes (bad CRC, wrong sequence: rejected and
//   counted; a duplicate is ignored), the drive is enabled, the position is within the limits,
//   the velocity within its limit and the position no further from the drive's present position
//   than the joint can travel in `jump_periods` command periods (plus a small allowance).
//   `fault_after_failures` rejected frames in a row on one joint fault that drive.
// - Watchdog: an enabled drive without a valid command for `watchdog_ms` decelerates at its
//   acceleration limit, holds, and disables itself; the master has to enable it again.
// - Emergency stop (frame 0x010, honoured even when its E2E check fails: stopping is the safe
//   side): every drive engages its brake at once and latches until a fault reset.
// - States of every drive at `state_rate_hz`, heartbeat and diagnostics at `heartbeat_rate_hz`.
//
// The logic is driven by `handleFrame` and `cycle` with explicit times, so tests run it on a
// virtual clock; `run` is the real-time loop of ngpmpc-bridge around them.

#include <atomic>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "ngpmpc/bridge/joint_drive.h"
#include "ngpmpc/bus/can_transport.h"
#include "ngpmpc/bus/e2e.h"
#include "ngpmpc/bus/joint_bus.h"

namespace ngpmpc::bridge {

struct BridgeOptions {
  double cycle_hz = 1000;         ///< drive cycle
  double state_rate_hz = 200;     ///< JointState frames per drive
  double heartbeat_rate_hz = 10;  ///< BridgeHeartbeat and BridgeDiagnostics
  double watchdog_ms = 100;
  double command_period_ms = 20;  ///< the master's control period: commands interpolate over it
  double jump_periods = 3;        ///< see the header comment
  double jump_allowance_rad = 0.05;
  int fault_after_failures = 3;
  double bandwidth_hz = 10;            ///< drive tracking bandwidth
  double nominal_inertia_kg_m2 = 1.0;  ///< reported torque = inertia * acceleration (no loads)
  /// Empty when valid, else the field and its limit.
  std::string validate() const;
};

struct BridgeCounters {
  uint64_t crc_errors = 0, sequence_errors = 0, duplicates = 0;
  uint64_t rejected_commands = 0;  ///< failed a limit or jump check
  uint64_t ignored_commands = 0;   ///< valid, but the drive was not enabled
  uint64_t rejected_controls = 0;  ///< drive control frames outside the alive-counter window
  uint64_t accepted_commands = 0;
  uint64_t watchdog_trips = 0, faults = 0, emergency_stops = 0;
  uint64_t emergency_stop_clears = 0;  ///< accepted ClearEmergencyStop frames
  uint64_t rejected_clears = 0;        ///< ClearEmergencyStop with a bad CRC or key
  uint64_t states_sent = 0, send_failures = 0;
};

class Bridge {
 public:
  /// `log` receives one line per event (state changes, faults, watchdog); may be empty.
  Bridge(bus::CanTransport& bus, const std::vector<DriveLimits>& limits,
         const std::vector<double>& q0, const BridgeOptions& options,
         std::function<void(const std::string&)> log = {});

  /// One received frame at time `now_ns` (CLOCK_MONOTONIC or a test's virtual clock).
  void handleFrame(const can_frame& frame, int64_t now_ns);
  /// One drive cycle ending at `now_ns`: watchdogs, drive steps, frames that are due.
  void cycle(int64_t now_ns);
  /// The real-time loop: cycles at cycle_hz, receiving between cycles, until `stop` is set;
  /// then brings every drive to rest, publishes its final state and returns.
  void run(const std::atomic<bool>& stop);

  bus::DriveState state(int joint) const { return joints_[joint].state; }
  const JointDrive& drive(int joint) const { return joints_[joint].drive; }
  const BridgeCounters& counters() const { return counters_; }
  int joints() const { return int(joints_.size()); }

 private:
  struct Joint {
    explicit Joint(const JointDrive& d) : drive(d) {}
    JointDrive drive;
    bus::DriveState state = bus::DriveState::kDisabled;
    bus::E2eChecker command_check;
    int64_t last_command_ns = 0;
    int failures = 0;
    bool limit_seen = false;
  };
  void handleCommand(const can_frame& f, int64_t now);
  void handleControl(const can_frame& f);
  void handleClearEmergencyStop(const can_frame& f);
  void emergencyStop(const std::string& why);
  void fail(int j, const std::string& why);
  void setState(int j, bus::DriveState s, const std::string& why);
  void publishStates();
  void publishHeartbeat(bus::NodeState state);
  void log(const std::string& line) const {
    if (log_) log_(line);
  }

  bus::CanTransport& bus_;
  BridgeOptions options_;
  std::function<void(const std::string&)> log_;
  std::vector<Joint> joints_;
  bus::E2eChecker control_check_, clear_check_;
  BridgeCounters counters_;
  int64_t start_ns_ = -1, last_cycle_ns_ = -1, next_state_ns_ = 0, next_heartbeat_ns_ = 0;
  uint8_t state_counter_[bus::kJoints] = {};
  uint8_t heartbeat_counter_ = 0, diagnostics_counter_ = 0;
  bool stopping_ = false;
};

}  // namespace ngpmpc::bridge
