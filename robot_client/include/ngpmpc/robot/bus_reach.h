#pragma once
// A reach carried out over the joint bus, as ngpmpc-robot runs it: wait for every drive's
// state, enable the drives, then at the control rate read the states (each carried forward by
// its velocity over its age, up to one state period), step the reach controller and send its
// command. When the states go stale or a drive faults, it stops
// commanding motion at once (disables the drives, which brake and hold) and, when states are
// fresh again for `recover_ms`, resets faults, enables the drives and resumes from where the arm
// stopped. An emergency stop is never cleared automatically.
//
// The control thread allocates nothing after start: events go into a preallocated ring that
// the calling thread logs.

#include <Eigen/Geometry>
#include <atomic>
#include <functional>
#include <string>
#include <vector>

#include "ngpmpc/common/periodic_loop.h"
#include "ngpmpc/robot/joint_bus_master.h"
#include "ngpmpc/robot/reach_controller.h"

namespace ngpmpc::robot {

struct BusReachOptions {
  double rate_hz = 50;
  int steps = 500;               ///< control steps while moving (interruptions do not count)
  double timeout_s = 60;         ///< the whole reach, waiting included
  double startup_timeout_s = 5;  ///< for the first states and the first enable
  double stale_ms = 50;          ///< joint states older than this: stop commanding motion
  double recover_ms = 100;       ///< fresh states this long before the drives are enabled again
  bool auto_recover = true;
  bool guidance = true;
  double safe_z_m = 0.5;
  uint64_t seed = 1;
  int rt_priority = 0;  ///< SCHED_FIFO priority of the control thread; 0 leaves it alone
  /// Arrival: with arrive_m > 0 the move ends before `steps` once the tool point has been
  /// within arrive_m of the goal (and, with arrive_deg > 0, its rotation within arrive_deg) for
  /// arrive_hold_steps control steps in a row; the drives then brake to rest as at the end.
  double arrive_m = 0;
  double arrive_deg = 0;
  int arrive_hold_steps = 5;
  /// A configuration that reaches the goal (IK), drawing the controller towards it in joint
  /// space (ReachController::plan); empty: none.
  Eigen::VectorXd q_goal;
  std::string validate() const;
};

struct BusReachEvent {
  int64_t t_ns = 0;  ///< CLOCK_MONOTONIC
  std::string what;
};

struct BusReachResult {
  bool completed = false;   ///< all steps done, or arrived (options' arrive_m)
  bool arrived = false;     ///< ended early at the goal (options' arrive_m)
  std::string stop_reason;  ///< why it ended early, when it did
  Eigen::VectorXd q_final;
  Eigen::Vector3d tcp_final = Eigen::Vector3d::Zero();
  double goal_error_m = 0;    ///< tool position from the goal, at rest
  double goal_error_deg = 0;  ///< tool rotation from the goal's, at rest
  bool guided = false;
  int steps = 0, hold_steps = 0, interruptions = 0, refused_commands = 0;
  LoopStats loop;
  JointBusMasterCounters bus;
  std::vector<BusReachEvent> events;
};

/// Runs one reach to `T_base_goal` on `bus` with the controller on `map`. `stop` ends it early
/// (SIGTERM). `on_event` is called from the calling thread for every event as it happens.
/// Throws std::runtime_error when the drives do not answer at start (no states, no enable).
BusReachResult runBusReach(bus::CanTransport& bus, const model::RobotModel& model,
                           const EsdfMap& map, const MppiOptions& mppi,
                           const Eigen::Isometry3d& T_base_goal, const BusReachOptions& options,
                           const std::atomic<bool>& stop,
                           const std::function<void(const BusReachEvent&)>& on_event = {});

/// `ngpmpc-robot clear-estop`: releases a latched emergency stop, the operator's explicit act
/// (a reach never does it). Waits for every drive's state, sends ClearEmergencyStop (again every
/// 200 ms) until no drive reports EmergencyStop, and returns the number of drives that were
/// latched (0: none was, nothing sent). Throws when the drives do not answer or stay latched
/// within `timeout_s`.
int clearEmergencyStop(bus::CanTransport& bus, const model::JointLimits& limits, uint8_t reason,
                       double timeout_s, const std::function<void(const std::string&)>& log = {});

}  // namespace ngpmpc::robot
