#pragma once
// One simulated joint drive, as position-controlled servo drives behave: each drive cycle
// (1 kHz) interpolates from the reference it had when a command arrived to the new position
// command over the command period (with the velocity command as feed-forward), then tracks that
// reference with a critically damped second-order loop. The drive enforces its own position,
// velocity and acceleration limits whatever it is commanded: commands are clamped, the
// acceleration is clamped, and the velocity towards a position limit never exceeds what the
// acceleration limit can stop before the limit. Written here because no library of the
// project's list simulates servo drives.
//
// Used by the firmware bridge (one per joint) and by the in-process simulated arm, so both move
// alike.

#include <Eigen/Core>
#include <vector>

namespace ngpmpc::bridge {

struct DriveLimits {
  double lower_rad = 0, upper_rad = 0;
  double velocity_rad_s = 0, acceleration_rad_s2 = 0;
};

/// One DriveLimits per joint from per-joint vectors of equal length (a robot model's limits).
std::vector<DriveLimits> driveLimits(const Eigen::VectorXd& lower_rad,
                                     const Eigen::VectorXd& upper_rad,
                                     const Eigen::VectorXd& velocity_rad_s,
                                     const Eigen::VectorXd& acceleration_rad_s2);

enum class DriveMotion {
  kTracking,  ///< following commands
  kBraking,   ///< decelerating at the acceleration limit towards rest
  kHolding,   ///< at rest, holding the position where it stopped
  kBraked,    ///< mechanical brake engaged (emergency stop): frozen at once
};

class JointDrive {
 public:
  JointDrive(const DriveLimits& limits, double q0_rad, double bandwidth_hz = 10.0);

  /// A new command; the reference moves to it over `period_s`. Values are clamped into the
  /// limits; non-finite values hold the last target at rest. Switches to tracking.
  void command(double q_rad, double qd_rad_s, double period_s);
  /// Decelerate at the acceleration limit, then hold where it stopped.
  void brake();
  /// Engage the mechanical brake: velocity zero now, position frozen.
  void engageBrake();
  /// Tracking again from the present state, reference at the present position and at rest.
  void resumeTracking();

  /// One drive cycle of `dt_s`.
  void step(double dt_s);

  double position() const { return q_; }
  double velocity() const { return qd_; }
  double acceleration() const { return a_; }
  /// A limit clamped the motion in a cycle since the last call (then cleared).
  bool takeLimitActive();
  DriveMotion motion() const { return motion_; }
  bool atRest() const {
    return motion_ == DriveMotion::kHolding || motion_ == DriveMotion::kBraked;
  }
  const DriveLimits& limits() const { return limits_; }

 private:
  DriveLimits limits_;
  double kp_, kd_;
  double q_, qd_ = 0, a_ = 0;
  // Interpolation of the reference from (start) to (target) over `period`.
  double start_q_, start_v_ = 0, target_q_, target_v_ = 0, period_ = 0.02, elapsed_ = 0;
  double hold_q_ = 0;
  DriveMotion motion_ = DriveMotion::kHolding;
  bool limit_active_ = false;
};

}  // namespace ngpmpc::bridge
