#include "ngpmpc/sim/simulated_arm.h"

#include <cmath>

namespace ngpmpc::sim {

SimulatedArm::SimulatedArm(const robot::RobotModel& model, const Eigen::VectorXd& q0, double bw)
    : model_(model),
      q_(model.clampToLimits(q0)),
      qd_(Eigen::VectorXd::Zero(model.dof())),
      q_cmd_prev_(q_),
      qd_cmd_prev_(qd_) {
  const double w = 2 * M_PI * bw;
  kp_ = w * w;
  kd_ = 2 * w;  // critically damped
}

void SimulatedArm::advance(const Eigen::VectorXd& q_cmd, const Eigen::VectorXd& qd_cmd,
                           double duration) {
  const robot::JointLimits& lim = model_.limits();
  const bool valid = q_cmd.allFinite() && qd_cmd.allFinite();
  const int steps = std::max(1, int(std::lround(duration / 0.001)));
  const double dt = duration / steps;
  for (int j = 0; j < model_.dof(); ++j) {
    const double target = valid ? std::clamp(q_cmd[j], lim.lower[j], lim.upper[j]) : q_cmd_prev_[j];
    const double target_v = valid ? std::clamp(qd_cmd[j], -lim.velocity[j], lim.velocity[j]) : 0.0;
    for (int s = 1; s <= steps; ++s) {
      const double f = double(s) / steps;
      const double q_ref = q_cmd_prev_[j] + f * (target - q_cmd_prev_[j]);
      const double qd_ref = qd_cmd_prev_[j] + f * (target_v - qd_cmd_prev_[j]);
      const double a_ff = (target_v - qd_cmd_prev_[j]) / duration;
      double a = a_ff + kp_ * (q_ref - q_[j]) + kd_ * (qd_ref - qd_[j]);
      a = std::clamp(a, -lim.acceleration[j], lim.acceleration[j]);
      qd_[j] = std::clamp(qd_[j] + a * dt, -lim.velocity[j], lim.velocity[j]);
      q_[j] += qd_[j] * dt;
      if (q_[j] < lim.lower[j] || q_[j] > lim.upper[j]) {
        q_[j] = std::clamp(q_[j], lim.lower[j], lim.upper[j]);
        qd_[j] = 0;  // the drive stops at its limit
      }
    }
    q_cmd_prev_[j] = target;
    qd_cmd_prev_[j] = target_v;
  }
}

}  // namespace ngpmpc::sim
