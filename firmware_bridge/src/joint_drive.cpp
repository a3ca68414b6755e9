#include "ngpmpc/bridge/joint_drive.h"

#include <algorithm>
#include <cmath>

namespace ngpmpc::bridge {
namespace {

// The largest velocity from which braking in steps of dt at `a` (v, v - a dt, ... while
// positive, each moving the joint for dt) stays within `room`. Exact for the discrete steps, so
// that a joint at the envelope can follow it down by a dt per step, never more.
double brakingEnvelope(double room, double a, double dt) {
  if (room <= 0) return 0;
  const double quantum = a * dt;
  const int n = int(std::min(std::sqrt(2 * room / a) / dt, 1e8));
  for (int m = std::max(0, n - 2); m <= n + 2; ++m) {
    // With floor(v / quantum) = m the braking distance is dt ((m+1) v - a dt^2 m (m+1) / 2).
    const double v = (room + a * dt * dt * m * (m + 1) / 2) / (dt * (m + 1));
    if (v >= m * quantum && v < (m + 1) * quantum) return v;
  }
  return std::max(0.0, std::sqrt(2 * a * room) - quantum);  // not reached; conservative
}

}  // namespace

std::vector<DriveLimits> driveLimits(const Eigen::VectorXd& lower, const Eigen::VectorXd& upper,
                                     const Eigen::VectorXd& velocity,
                                     const Eigen::VectorXd& acceleration) {
  std::vector<DriveLimits> out;
  for (int j = 0; j < lower.size(); ++j)
    out.push_back({lower[j], upper[j], velocity[j], acceleration[j]});
  return out;
}

JointDrive::JointDrive(const DriveLimits& limits, double q0, double bandwidth_hz)
    : limits_(limits) {
  const double w = 2 * M_PI * bandwidth_hz;
  kp_ = w * w;
  kd_ = 2 * w;  // critically damped
  q_ = std::clamp(q0, limits.lower_rad, limits.upper_rad);
  start_q_ = target_q_ = hold_q_ = q_;
}

void JointDrive::command(double q, double qd, double period) {
  if (motion_ == DriveMotion::kBraked) return;
  // Start from where the reference is now (the last target when the previous interpolation is
  // complete, as it is when commands come on time).
  const double f = period_ > 0 ? std::min(elapsed_ / period_, 1.0) : 1.0;
  double ref_q = start_q_ + f * (target_q_ - start_q_);
  double ref_v = start_v_ + f * (target_v_ - start_v_);
  if (elapsed_ > period_) ref_q = target_q_ + target_v_ * std::min(elapsed_ - period_, period_);
  if (motion_ != DriveMotion::kTracking) {
    ref_q = q_;
    ref_v = qd_;
  }
  start_q_ = ref_q;
  start_v_ = ref_v;
  const bool valid = std::isfinite(q) && std::isfinite(qd);
  target_q_ = valid ? std::clamp(q, limits_.lower_rad, limits_.upper_rad) : start_q_;
  target_v_ = valid ? std::clamp(qd, -limits_.velocity_rad_s, limits_.velocity_rad_s) : 0.0;
  period_ = std::max(period, 1e-4);
  elapsed_ = 0;
  motion_ = DriveMotion::kTracking;
}

void JointDrive::brake() {
  if (motion_ == DriveMotion::kTracking) motion_ = DriveMotion::kBraking;
}

void JointDrive::engageBrake() {
  motion_ = DriveMotion::kBraked;
  qd_ = 0;
  a_ = 0;
  hold_q_ = q_;
}

void JointDrive::resumeTracking() {
  start_q_ = target_q_ = q_;
  start_v_ = target_v_ = 0;
  elapsed_ = period_;
  motion_ = DriveMotion::kTracking;
}

bool JointDrive::takeLimitActive() {
  const bool a = limit_active_;
  limit_active_ = false;
  return a;
}

void JointDrive::step(double dt) {
  const double amax = limits_.acceleration_rad_s2, vmax = limits_.velocity_rad_s;
  double a = 0;
  switch (motion_) {
    case DriveMotion::kBraked:
      a_ = 0;
      return;
    case DriveMotion::kTracking: {
      elapsed_ += dt;
      double ref_q, ref_v, a_ff = 0;
      if (elapsed_ <= period_ + 1e-12) {
        const double f = elapsed_ / period_;
        ref_q = start_q_ + f * (target_q_ - start_q_);
        ref_v = start_v_ + f * (target_v_ - start_v_);
        a_ff = (target_v_ - start_v_) / period_;
      } else if (elapsed_ <= 2 * period_) {  // a late command: go on along the feed-forward
        ref_q = target_q_ + target_v_ * (elapsed_ - period_);
        ref_v = target_v_;
      } else {  // no command for a whole period more: stay at the last extrapolated point
        ref_q = target_q_ + target_v_ * period_;
        ref_v = 0;
      }
      ref_q = std::clamp(ref_q, limits_.lower_rad, limits_.upper_rad);
      a = a_ff + kp_ * (ref_q - q_) + kd_ * (ref_v - qd_);
      break;
    }
    case DriveMotion::kBraking:
      a = -qd_ / dt;
      if (std::abs(qd_) <= amax * dt) {
        motion_ = DriveMotion::kHolding;
        hold_q_ = q_ + 0.5 * qd_ * dt;
      }
      break;
    case DriveMotion::kHolding:
      a = kp_ * (hold_q_ - q_) - kd_ * qd_;
      break;
  }
  if (std::abs(a) > amax) limit_active_ = true;
  a = std::clamp(a, -amax, amax);
  double qd = qd_ + a * dt;
  // Never faster than the acceleration limit can stop before a position limit.
  const double v_up = brakingEnvelope(limits_.upper_rad - q_, amax, dt);
  const double v_down = brakingEnvelope(q_ - limits_.lower_rad, amax, dt);
  const double hi = std::min(vmax, v_up), lo = -std::min(vmax, v_down);
  if (qd > hi || qd < lo) limit_active_ = true;
  qd = std::clamp(qd, lo, hi);
  a_ = (qd - qd_) / dt;
  qd_ = qd;
  q_ += qd_ * dt;
  if (q_ < limits_.lower_rad || q_ > limits_.upper_rad) {
    q_ = std::clamp(q_, limits_.lower_rad, limits_.upper_rad);
    qd_ = 0;  // the drive stops at its limit
    limit_active_ = true;
  }
}

}  // namespace ngpmpc::bridge
