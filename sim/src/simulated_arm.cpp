#include "ngpmpc/sim/simulated_arm.h"

#include <cmath>

namespace ngpmpc::sim {

SimulatedArm::SimulatedArm(const model::RobotModel& model, const Eigen::VectorXd& q0, double bw)
    : q_(model.clampToLimits(q0)), qd_(Eigen::VectorXd::Zero(model.dof())) {
  const model::JointLimits& lim = model.limits();
  const std::vector<bridge::DriveLimits> limits =
      bridge::driveLimits(lim.lower, lim.upper, lim.velocity, lim.acceleration);
  for (int j = 0; j < model.dof(); ++j) {
    drives_.emplace_back(limits[j], q_[j], bw);
    drives_.back().resumeTracking();
  }
}

void SimulatedArm::advance(const Eigen::VectorXd& q_cmd, const Eigen::VectorXd& qd_cmd,
                           double duration) {
  const bool valid = q_cmd.allFinite() && qd_cmd.allFinite();
  const int steps = std::max(1, int(std::lround(duration / 0.001)));
  const double dt = duration / steps;
  for (size_t j = 0; j < drives_.size(); ++j) {
    bridge::JointDrive& d = drives_[j];
    if (valid)
      d.command(q_cmd[j], qd_cmd[j], duration);
    else
      d.command(NAN, NAN, duration);  // hold the last target at rest
    for (int s = 0; s < steps; ++s) d.step(dt);
    q_[j] = d.position();
    qd_[j] = d.velocity();
  }
}

}  // namespace ngpmpc::sim
