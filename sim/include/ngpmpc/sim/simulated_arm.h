#pragma once
// A simulated arm that tracks joint commands the way position-controlled drives do: each 1 kHz
// drive cycle interpolates from the previous position command to the new one (with the velocity
// command as feed-forward) and tracks that reference with a critically damped second-order loop,
// with the drives' own position, velocity and acceleration limits enforced whatever is
// commanded.

#include <Eigen/Core>

#include "ngpmpc/robot/robot_model.h"

namespace ngpmpc::sim {

class SimulatedArm {
 public:
  SimulatedArm(const robot::RobotModel& model, const Eigen::VectorXd& q0,
               double bandwidth_hz = 10.0);
  /// Advances `duration_s` towards the command (q, qd); non-finite commands are ignored (hold).
  void advance(const Eigen::VectorXd& q_cmd, const Eigen::VectorXd& qd_cmd, double duration_s);
  const Eigen::VectorXd& q() const { return q_; }
  const Eigen::VectorXd& qd() const { return qd_; }

 private:
  const robot::RobotModel& model_;
  Eigen::VectorXd q_, qd_, q_cmd_prev_, qd_cmd_prev_;
  double kp_, kd_;
};

}  // namespace ngpmpc::sim
