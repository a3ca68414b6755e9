#pragma once
// The robot side of the joint bus: sends the controller's commands (checked finite and within
// the joint limits first), drive requests, emergency stops and heartbeats; a receive thread
// reads the drives' states (E2E checked), and declares the states stale when any joint has not
// reported for `stale_ms`: from then on the control loop must stop commanding motion.
//
// Thread safety: one receive thread inside; every public function may be called from the
// control thread. `latest`, `health` and the send functions allocate nothing and never throw.

#include <Eigen/Core>
#include <array>
#include <atomic>
#include <functional>
#include <mutex>
#include <string>
#include <thread>

#include "ngpmpc/bus/can_transport.h"
#include "ngpmpc/bus/e2e.h"
#include "ngpmpc/bus/joint_bus.h"
#include "ngpmpc/model/robot_model.h"

namespace ngpmpc::robot {

struct JointBusMasterOptions {
  double stale_ms = 50;  ///< states older than this: the link is lost
  /// Empty when valid, else the field and its limit.
  std::string validate() const;
};

enum class BusHealth {
  kWaiting,     ///< not every joint has reported yet
  kOk,          ///< fresh states from every joint, no drive in fault
  kStale,       ///< some joint's state is older than stale_ms (bridge or bus lost)
  kDriveFault,  ///< a drive reports fault or emergency stop
};
const char* toString(BusHealth h);

struct JointBusStates {
  Eigen::Matrix<double, bus::kJoints, 1> q = Eigen::Matrix<double, bus::kJoints, 1>::Zero();
  Eigen::Matrix<double, bus::kJoints, 1> qd = Eigen::Matrix<double, bus::kJoints, 1>::Zero();
  std::array<bus::DriveState, bus::kJoints> state{};
  std::array<bool, bus::kJoints> holding{};
  std::array<int64_t, bus::kJoints> received_ns{};  ///< 0: never
};

struct JointBusMasterCounters {
  uint64_t states = 0, crc_errors = 0, sequence_errors = 0, duplicates = 0;
  uint64_t commands_sent = 0, commands_refused = 0, send_failures = 0;
  uint64_t stale_events = 0;
  int64_t last_stale_detected_ns = 0;  ///< CLOCK_MONOTONIC when the states last went stale
  /// When they were due to be declared stale (oldest state + stale_ms): the detection's
  /// lateness is last_stale_detected_ns minus this, the receive thread's wake-up latency.
  int64_t last_stale_due_ns = 0;
};

class JointBusMaster {
 public:
  /// `log`: one line per event, called from the receive thread (may be empty).
  JointBusMaster(bus::CanTransport& bus, const model::JointLimits& limits,
                 const JointBusMasterOptions& options = {},
                 std::function<void(const std::string&)> log = {});
  ~JointBusMaster();
  JointBusMaster(const JointBusMaster&) = delete;
  JointBusMaster& operator=(const JointBusMaster&) = delete;

  void start();  ///< starts the receive thread
  void stop();   ///< joins it

  /// The latest states of every joint.
  void latest(JointBusStates* out) const;
  BusHealth health(int64_t now_ns) const;
  /// True when every joint reports `state`.
  bool allIn(bus::DriveState state) const;

  /// Checks then sends one command per joint. False, and nothing sent, when a value is not
  /// finite or outside the joint's position or velocity limits; false too when the bus refuses.
  bool sendCommand(const Eigen::VectorXd& q_rad, const Eigen::VectorXd& qd_rad_s);
  bool sendRequest(bus::DriveRequest request);  ///< to every drive
  bool sendEmergencyStop(uint8_t reason);
  /// The operator's release of a latched emergency stop (source 3, the operator tool).
  bool sendClearEmergencyStop(uint8_t reason);
  bool sendHeartbeat(bus::NodeState state, uint32_t uptime_ms);

  JointBusMasterCounters counters() const;

 private:
  void receiveLoop();
  bool send(const can_frame& f);

  bus::CanTransport& bus_;
  model::JointLimits limits_;
  JointBusMasterOptions options_;
  std::function<void(const std::string&)> log_;
  mutable std::mutex mutex_;
  JointBusStates states_;
  JointBusMasterCounters counters_;
  std::array<bus::E2eChecker, bus::kJoints> checkers_{};
  bool stale_ = false;
  bool failed_reported_ = false;  // receive thread only
  std::atomic<bool> running_{false};
  std::thread thread_;
  std::array<uint8_t, bus::kJoints> command_counter_{};
  uint8_t control_counter_ = 0, estop_counter_ = 0, clear_counter_ = 0, heartbeat_counter_ = 0;
};

}  // namespace ngpmpc::robot
