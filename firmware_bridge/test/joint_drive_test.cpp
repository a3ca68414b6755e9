#include "ngpmpc/bridge/joint_drive.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

namespace ngpmpc::bridge {
namespace {

const DriveLimits kLimits{-1.0, 1.5, 2.0, 10.0};

TEST(JointDrive, TracksAReachableCommand) {
  JointDrive d(kLimits, 0.0);
  d.resumeTracking();
  for (int k = 0; k < 150; ++k) {  // 3 s of 50 Hz commands to 0.5 rad
    d.command(0.5, 0.0, 0.02);
    for (int s = 0; s < 20; ++s) d.step(0.001);
  }
  EXPECT_NEAR(d.position(), 0.5, 1e-4);
  EXPECT_NEAR(d.velocity(), 0.0, 1e-3);
}

// Whatever it is commanded, the drive stays within its position, velocity and acceleration
// limits (property over random, non-finite and jumping commands).
TEST(JointDrive, LimitsHoldWhateverIsCommanded) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-50, 50);
  JointDrive d(kLimits, 0.2);
  d.resumeTracking();
  double prev_v = 0;
  for (int k = 0; k < 3000; ++k) {
    double q = u(rng), v = u(rng);
    if (k % 97 == 0) q = NAN;
    if (k % 89 == 0) v = INFINITY;
    d.command(q, v, 0.02);
    for (int s = 0; s < 20; ++s) {
      d.step(0.001);
      ASSERT_GE(d.position(), kLimits.lower_rad);
      ASSERT_LE(d.position(), kLimits.upper_rad);
      ASSERT_LE(std::abs(d.velocity()), kLimits.velocity_rad_s + 1e-12);
      ASSERT_LE(std::abs(d.velocity() - prev_v), kLimits.acceleration_rad_s2 * 0.001 + 1e-9)
          << "command " << k << " step " << s;
      prev_v = d.velocity();
    }
  }
}

TEST(JointDrive, BrakeDeceleratesAtTheLimitThenHolds) {
  JointDrive d(kLimits, -0.9);
  d.resumeTracking();
  for (int k = 0; k < 40 && d.velocity() < 1.9; ++k) {
    d.command(d.position() + 0.04, 2.0, 0.02);
    for (int s = 0; s < 20; ++s) d.step(0.001);
  }
  const double v0 = d.velocity();
  ASSERT_GT(v0, 1.0);
  d.brake();
  int steps = 0;
  while (!d.atRest() && steps < 2000) {
    d.step(0.001);
    ++steps;
  }
  // Braking time at maximum deceleration, within one cycle.
  EXPECT_NEAR(steps * 0.001, v0 / kLimits.acceleration_rad_s2, 0.002);
  const double q_stop = d.position();
  for (int s = 0; s < 500; ++s) d.step(0.001);
  EXPECT_NEAR(d.position(), q_stop, 1e-3);
  EXPECT_TRUE(d.atRest());
  d.command(1.0, 0, 0.02);  // a command resumes tracking
  EXPECT_EQ(d.motion(), DriveMotion::kTracking);
}

TEST(JointDrive, EngagedBrakeStopsAtOnce) {
  JointDrive d(kLimits, 0.0);
  d.resumeTracking();
  for (int k = 0; k < 10; ++k) {
    d.command(d.position() + 0.03, 1.5, 0.02);
    for (int s = 0; s < 20; ++s) d.step(0.001);
  }
  ASSERT_GT(d.velocity(), 0.5);
  d.engageBrake();
  const double q = d.position();
  d.step(0.001);
  d.command(1.0, 1.0, 0.02);  // ignored while braked
  for (int s = 0; s < 100; ++s) d.step(0.001);
  EXPECT_EQ(d.velocity(), 0.0);
  EXPECT_EQ(d.position(), q);
}

}  // namespace
}  // namespace ngpmpc::bridge
