#pragma once
// A simulated arm in-process: one simulated drive per joint (firmware_bridge's JointDrive, the
// same model the firmware bridge runs), stepped at the drives' 1 kHz cycle. Each command is
// interpolated over the time until the next one, with the drives' own position, velocity and
// acceleration limits enforced whatever is commanded.

#include <Eigen/Core>
#include <vector>

#include "ngpmpc/bridge/joint_drive.h"
#include "ngpmpc/model/robot_model.h"

namespace ngpmpc::sim {

class SimulatedArm {
 public:
  SimulatedArm(const model::RobotModel& model, const Eigen::VectorXd& q0,
               double bandwidth_hz = 10.0);
  /// Advances `duration_s` towards the command (q, qd); non-finite commands are ignored (hold).
  void advance(const Eigen::VectorXd& q_cmd, const Eigen::VectorXd& qd_cmd, double duration_s);
  const Eigen::VectorXd& q() const { return q_; }
  const Eigen::VectorXd& qd() const { return qd_; }

 private:
  std::vector<bridge::JointDrive> drives_;
  Eigen::VectorXd q_, qd_;
};

}  // namespace ngpmpc::sim
