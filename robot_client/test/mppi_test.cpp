// The MPPI controller: reaching, limits, and safe outcomes on bad maps and goals.

#include <gtest/gtest.h>

#include <fstream>
#include <random>

#include "ngpmpc/model/sphere_fit.h"
#include "ngpmpc/robot/mppi.h"
#include "ngpmpc/robot/reach.h"

namespace ngpmpc::robot {
namespace {

// An ESDF over the table with one axis-aligned box obstacle (exact box distance), table top z=0.
DenseGrid boxWorld(const Eigen::AlignedBox3d& box, double voxel = 0.01) {
  const GridSpec spec = GridSpec::covering({0.0, -0.5, 0.0}, {0.9, 0.5, 0.6}, voxel);
  DenseGrid g(spec);
  for (int i = 0; i < spec.dims.x(); ++i)
    for (int j = 0; j < spec.dims.y(); ++j)
      for (int k = 0; k < spec.dims.z(); ++k) {
        const Eigen::Vector3d p = spec.point(i, j, k);
        const Eigen::Vector3d q = (p - box.center()).cwiseAbs() - 0.5 * box.sizes();
        const double d_box = q.cwiseMax(0.0).norm() + std::min(q.maxCoeff(), 0.0);
        g.at(i, j, k) = float(std::min(d_box, p.z()));
      }
  return g;
}

Eigen::VectorXd ready() {
  Eigen::VectorXd q(7);
  q << 0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785;
  return q;
}

MppiOptions fast() {
  MppiOptions o;
  o.particles = 96;
  o.horizon = 20;
  return o;
}

struct Trace {
  Eigen::VectorXd q, qd;
  std::vector<ControlStatus> status;
  double worst_clearance = 1e9;
};

// Ideal drives: the arm is where it was commanded.
Trace run(const model::RobotModel& model, MppiController& c, Eigen::VectorXd q, int steps) {
  Trace r{q, Eigen::VectorXd::Zero(model.dof()), {}, 1e9};
  JointCommand cmd{Eigen::VectorXd(model.dof()), Eigen::VectorXd(model.dof())};
  for (int s = 0; s < steps; ++s) {
    r.status.push_back(c.step(r.q, r.qd, &cmd));
    EXPECT_TRUE(cmd.q.allFinite() && cmd.qd.allFinite());
    EXPECT_TRUE(model.withinLimits(cmd.q));
    EXPECT_TRUE((cmd.qd.cwiseAbs().array() <= model.limits().velocity.array() + 1e-12).all());
    EXPECT_TRUE(((cmd.qd - r.qd).cwiseAbs().array() <=
                 model.limits().acceleration.array() * c.options().dt_s + 1e-9)
                    .all());
    r.q = cmd.q;
    r.qd = cmd.qd;
    r.worst_clearance = std::min(r.worst_clearance, c.clearance(r.q));
  }
  return r;
}

TEST(Mppi, ReachesAGoalAroundAnObstacleWithinLimits) {
  const model::RobotModel panda = model::RobotModel::panda();
  const EsdfMap map(boxWorld(
      Eigen::AlignedBox3d(Eigen::Vector3d(0.45, -0.05, 0.0), Eigen::Vector3d(0.55, 0.05, 0.12))));
  MppiController c(panda, map, fast());
  Eigen::VectorXd q_goal(7);
  q_goal << 0.6, 0.1, 0.0, -2.0, 0.0, 2.1, 0.785;
  const Eigen::Isometry3d goal = panda.tipPose(q_goal);
  c.setGoal(goal);
  const Trace r = run(panda, c, ready(), 300);
  EXPECT_LT((panda.tipPose(r.q).translation() - goal.translation()).norm(), 0.01);
  EXPECT_GE(r.worst_clearance, 0.0);
}

TEST(Mppi, DeterministicWithASeed) {
  const model::RobotModel panda = model::RobotModel::panda();
  const EsdfMap map(boxWorld(
      Eigen::AlignedBox3d(Eigen::Vector3d(0.45, -0.05, 0.0), Eigen::Vector3d(0.55, 0.05, 0.12))));
  Eigen::VectorXd q_goal(7);
  q_goal << 0.4, 0.0, 0.0, -2.0, 0.0, 2.1, 0.785;
  MppiController a(panda, map, fast()), b(panda, map, fast());
  a.setGoal(panda.tipPose(q_goal));
  b.setGoal(panda.tipPose(q_goal));
  const Trace ra = run(panda, a, ready(), 20), rb = run(panda, b, ready(), 20);
  EXPECT_EQ(ra.q, rb.q);
}

TEST(Mppi, NanFilledMapHolds) {
  const model::RobotModel panda = model::RobotModel::panda();
  DenseGrid g =
      boxWorld(Eigen::AlignedBox3d(Eigen::Vector3d(0.4, -0.1, 0), Eigen::Vector3d(0.5, 0.1, 0.1)));
  for (float& v : g.values()) v = std::numeric_limits<float>::quiet_NaN();
  const EsdfMap map(g);
  MppiController c(panda, map, fast());
  c.setGoal(panda.tipPose(Eigen::VectorXd::Zero(7)));
  Trace r{ready(), Eigen::VectorXd::Constant(7, 0.5), {}, 0};
  JointCommand cmd{Eigen::VectorXd(7), Eigen::VectorXd(7)};
  for (int s = 0; s < 60; ++s) {
    EXPECT_EQ(c.step(r.q, r.qd, &cmd), ControlStatus::kMapInvalid);
    ASSERT_TRUE(panda.withinLimits(cmd.q));
    r.q = cmd.q;
    r.qd = cmd.qd;
  }
  EXPECT_LT(r.qd.cwiseAbs().maxCoeff(), 1e-12);  // braked to a stop within its limits
}

TEST(Mppi, GoalOutOfReachStaysWithinLimits) {
  const model::RobotModel panda = model::RobotModel::panda();
  const EsdfMap map(
      boxWorld(Eigen::AlignedBox3d(Eigen::Vector3d(0.6, 0.3, 0), Eigen::Vector3d(0.7, 0.4, 0.1))));
  MppiController c(panda, map, fast());
  Eigen::Isometry3d far = Eigen::Isometry3d::Identity();
  far.translation() = Eigen::Vector3d(2.0, 0.0, 0.3);
  c.setGoal(far);
  const Trace r = run(panda, c, ready(), 150);
  EXPECT_GE(r.worst_clearance, 0.0);
}

TEST(Mppi, GoalInsideAnObstacleStopsOutsideIt) {
  const model::RobotModel panda = model::RobotModel::panda();
  const Eigen::AlignedBox3d box(Eigen::Vector3d(0.45, -0.08, 0), Eigen::Vector3d(0.61, 0.08, 0.2));
  const EsdfMap map(boxWorld(box));
  MppiController c(panda, map, fast());
  Eigen::Isometry3d goal = panda.tipPose(ready());
  goal.translation() = Eigen::Vector3d(0.53, 0.0, 0.1);  // the middle of the box
  c.setGoal(goal);
  const Trace r = run(panda, c, ready(), 200);
  EXPECT_GE(r.worst_clearance, 0.0);
}

TEST(Mppi, StartInCollisionNeverGoesDeeper) {
  const model::RobotModel panda = model::RobotModel::panda();
  // The box swallows the hand at the ready configuration.
  const Eigen::Vector3d hand = panda.tipPose(ready()).translation();
  const Eigen::AlignedBox3d box(hand - Eigen::Vector3d(0.05, 0.05, 0.05),
                                hand + Eigen::Vector3d(0.05, 0.05, 0.05));
  const EsdfMap map(boxWorld(box));
  MppiController c(panda, map, fast());
  Eigen::VectorXd q_goal(7);
  q_goal << -0.6, 0.1, 0.0, -2.0, 0.0, 2.1, 0.785;
  c.setGoal(panda.tipPose(q_goal));
  const double start = c.penetration(ready());
  ASSERT_GT(start, 0.0);
  // Step by step, the total penetration depth never grows.
  Eigen::VectorXd q = ready(), qd = Eigen::VectorXd::Zero(7);
  JointCommand cmd{Eigen::VectorXd(7), Eigen::VectorXd(7)};
  double depth = start;
  for (int s = 0; s < 150; ++s) {
    c.step(q, qd, &cmd);
    ASSERT_TRUE(panda.withinLimits(cmd.q));
    q = cmd.q;
    qd = cmd.qd;
    const double now = c.penetration(q);
    ASSERT_LE(now, depth + 1e-9) << "step " << s;
    depth = now;
  }
  const Trace r{q, qd, {}, 0};
  // It backs out: the final configuration is clear of the box.
  EXPECT_GT(c.clearance(r.q), 0.0);
}

TEST(Mppi, AThreeJointRobotWithFittedSpheresReachesAGoal) {
  const std::filesystem::path data =
      std::filesystem::path(NGPMPC_SOURCE_DIR) / "robot_client/test/data";
  const auto dir = std::filesystem::temp_directory_path() / "ngpmpc_mppi_test";
  std::filesystem::create_directories(dir);
  std::ofstream(dir / "three.yaml")
      << "tip_link: tool\nacceleration_limits: [6, 6, 6]\njerk_limits: [60, 60, 60]\n"
      << model::sphereYaml(model::readCapsules(data / "three_joint_capsules.yaml", {}), 0.005);
  const model::RobotModel arm =
      model::RobotModel::load(data / "three_joint.urdf", dir / "three.yaml");
  const EsdfMap map(
      boxWorld(Eigen::AlignedBox3d(Eigen::Vector3d(0.6, 0.3, 0), Eigen::Vector3d(0.7, 0.4, 0.05))));
  MppiController c(arm, map, fast());
  const Eigen::Isometry3d goal = arm.tipPose(Eigen::Vector3d(0.5, 0.4, -0.6));
  c.setGoal(goal);
  const Trace r = run(arm, c, Eigen::Vector3d(0.0, -0.3, 0.3), 250);
  EXPECT_LT((arm.tipPose(r.q).translation() - goal.translation()).norm(), 0.01);
  EXPECT_GE(r.worst_clearance, 0.0);
}

TEST(Mppi, RejectsBadOptions) {
  const model::RobotModel panda = model::RobotModel::panda();
  const EsdfMap map;
  MppiOptions o;
  o.particles = 2;
  EXPECT_THROW(MppiController(panda, map, o), std::invalid_argument);
  o = MppiOptions();
  o.buffer_m = -0.01;
  EXPECT_THROW(MppiController(panda, map, o), std::invalid_argument);
}

}  // namespace
}  // namespace ngpmpc::robot

namespace ngpmpc::robot {
namespace {

TEST(JointPathGuide, PathKeepsTheClearanceAndEndsAtTheGoal) {
  const model::RobotModel panda = model::RobotModel::panda();
  const Eigen::AlignedBox3d box(Eigen::Vector3d(0.45, -0.1, 0.0), Eigen::Vector3d(0.55, 0.1, 0.2));
  const EsdfMap map(boxWorld(box));
  MppiController c(panda, map, fast());
  Eigen::VectorXd q_goal(7);
  q_goal << 0.6, 0.1, 0.0, -2.0, 0.0, 2.1, 0.785;
  const Eigen::Isometry3d start = panda.tipPose(ready()), goal = panda.tipPose(q_goal);
  const std::vector<Eigen::Isometry3d> legs = liftTravelDescend(start, goal, 0.5);
  ASSERT_EQ(legs.size(), 3u);  // lift, travel, descend
  EXPECT_NEAR(legs[0].translation().z(), 0.5, 1e-12);
  EXPECT_EQ(liftTravelDescend(start, start, 0.5).size(), 1u);  // no hop: straight to the goal
  JointPathGuide guide(
      panda, ready(), legs, [&](const Eigen::VectorXd& q) { return c.clearance(q); }, 0.01);
  ASSERT_TRUE(guide.valid());
  for (const Eigen::VectorXd& q : guide.path()) EXPECT_GE(c.clearance(q), 0.01);
  EXPECT_LT((panda.tipPose(guide.path().back()).translation() - goal.translation()).norm(), 1e-3);
  // The reference moves ahead as the arm follows it.
  Eigen::VectorXd q = ready();
  const Eigen::VectorXd first = guide.reference(q);
  for (int i = 0; i < 20; ++i) q = guide.reference(q);
  EXPECT_GT((q - first).norm(), 0.1);
}

// The map has an obstacle where the arm starts (a map error next to the arm, or a touch): the
// path may start inside the buffer, but never gets closer than the best clearance so far less
// 2 mm, until it is clear by the buffer.
TEST(JointPathGuide, StartInsideTheBufferOnlyMovesAway) {
  const model::RobotModel panda = model::RobotModel::panda();
  const Eigen::AlignedBox3d box(Eigen::Vector3d(0.45, -0.1, 0.0), Eigen::Vector3d(0.55, 0.1, 0.2));
  const EsdfMap map(boxWorld(box));
  MppiController c(panda, map, fast());
  Eigen::VectorXd q_goal(7);
  q_goal << 0.6, 0.1, 0.0, -2.0, 0.0, 2.1, 0.785;
  const Eigen::Isometry3d start = panda.tipPose(ready()), goal = panda.tipPose(q_goal);
  const double real = c.clearance(ready());
  for (double at_start : {0.004, -0.005}) {
    // A phantom obstacle at the arm, fading over 0.3 rad of joint-space distance.
    auto clearance = [&](const Eigen::VectorXd& q) {
      const double fade = std::max(0.0, 1.0 - (q - ready()).norm() / 0.3);
      return c.clearance(q) - (real - at_start) * fade;
    };
    JointPathGuide guide(panda, ready(), liftTravelDescend(start, goal, 0.5), clearance, 0.01);
    ASSERT_TRUE(guide.valid()) << at_start << ": " << guide.failure();
    EXPECT_TRUE(guide.failure().empty());
    double best = at_start;
    for (const Eigen::VectorXd& q : guide.path()) {
      const double now = clearance(q);
      EXPECT_GE(now, std::min(0.01, best) - 0.002 - 1e-9) << at_start;
      best = std::max(best, now);
    }
    EXPECT_GE(best, 0.01);
    EXPECT_LT((panda.tipPose(guide.path().back()).translation() - goal.translation()).norm(), 1e-3);
  }
}

// The self offset moves only the gaps between the arm's own spheres: over random
// configurations the difference is between 0 (the map limits) and the offset (the body limits),
// and both cases occur.
TEST(Mppi, SelfOffsetMovesOnlyTheArmsOwnGaps) {
  const model::RobotModel panda = model::RobotModel::panda();
  const Eigen::AlignedBox3d box(Eigen::Vector3d(0.45, -0.1, 0.0), Eigen::Vector3d(0.55, 0.1, 0.2));
  const EsdfMap map(boxWorld(box));
  MppiController c(panda, map, fast());
  std::mt19937_64 rng(3);
  const model::JointLimits& lim = panda.limits();
  int by_map = 0, by_body = 0;
  for (int n = 0; n < 400; ++n) {
    Eigen::VectorXd q(7);
    for (int j = 0; j < 7; ++j)
      q[j] = std::uniform_real_distribution<double>(lim.lower[j], lim.upper[j])(rng);
    const double d = c.clearance(q, 0.01) - c.clearance(q);
    ASSERT_GE(d, -1e-12);
    ASSERT_LE(d, 0.01 + 1e-12);
    by_map += d < 1e-12;
    by_body += d > 0.01 - 1e-12;
  }
  EXPECT_GT(by_map, 0);
  EXPECT_GT(by_body, 0);
}

TEST(JointPathGuide, FailureNamesTheWaypoint) {
  const model::RobotModel panda = model::RobotModel::panda();
  const Eigen::AlignedBox3d box(Eigen::Vector3d(0.45, -0.1, 0.0), Eigen::Vector3d(0.55, 0.1, 0.2));
  const EsdfMap map(boxWorld(box));
  MppiController c(panda, map, fast());
  auto clearance = [&](const Eigen::VectorXd& q) { return c.clearance(q); };
  const Eigen::Isometry3d start = panda.tipPose(ready());
  // A goal inside the box: every IK solution there is blocked.
  Eigen::Isometry3d inside = start;
  inside.translation() = Eigen::Vector3d(0.5, 0.0, 0.15);
  JointPathGuide blocked(panda, ready(), liftTravelDescend(start, inside, 0.5), clearance, 0.01);
  EXPECT_FALSE(blocked.valid());
  EXPECT_FALSE(blocked.unreachable());
  EXPECT_NE(blocked.failure().find("clearance below the buffer"), std::string::npos)
      << blocked.failure();
  // A goal out of the arm's reach.
  Eigen::Isometry3d far = start;
  far.translation() = Eigen::Vector3d(1.5, 0.0, 0.3);
  JointPathGuide unreachable(panda, ready(), {far}, clearance, 0.01);
  EXPECT_FALSE(unreachable.valid());
  EXPECT_TRUE(unreachable.unreachable());
  EXPECT_NE(unreachable.failure().find("waypoint"), std::string::npos);
  EXPECT_NE(unreachable.failure().find("no IK solution"), std::string::npos);
}

}  // namespace
}  // namespace ngpmpc::robot
