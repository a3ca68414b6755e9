// The Table II protocol: admissible poses, closed-loop runs, and the metrics' definitions.

#include <gtest/gtest.h>

#include "ngpmpc/sim/control_eval.h"
#include "test_scenes.h"

namespace ngpmpc::sim {
namespace {

robot::EsdfMap groundTruthMap(const GroundTruth& gt) {
  const Scene& s = gt.scene();
  const Eigen::Vector3d pad = Eigen::Vector3d::Constant(0.05);
  return robot::EsdfMap(
      gt.evaluate(GridSpec::covering(s.workspace_min - pad, s.workspace_max + pad, 0.01)));
}

TEST(ControlEval, AdmissiblePosesPointDownAtTheHeightWithClearance) {
  const GroundTruth gt(loadScene(test::bundledScene(2)));
  const model::RobotModel panda = model::RobotModel::panda();
  ControlEvalOptions o;
  std::mt19937_64 rng(4);
  for (int n = 0; n < 5; ++n) {
    const auto pose = drawAdmissiblePose(gt, panda, o, rng);
    ASSERT_TRUE(pose);
    const Eigen::Isometry3d tcp = panda.tipPose(pose->q);
    EXPECT_LT((tcp.translation() - pose->T_base_tcp.translation()).norm(), 1e-3);
    EXPECT_NEAR(tcp.translation().z(), 0.10, 1e-3);
    EXPECT_NEAR(tcp.linear().col(2).z(), -1.0, 1e-3);  // gripper straight down
    EXPECT_TRUE(panda.withinLimits(pose->q));
    std::vector<Eigen::Isometry3d> links;
    std::vector<Eigen::Vector3d> centres;
    panda.linkPoses(pose->q, &links);
    panda.sphereCentres(links, &centres);
    for (const int s : panda.environmentSpheres())
      EXPECT_GE(gt.signedDistance(centres[s]) - panda.spheres()[s].radius_m, o.buffer_m - 1e-9);
  }
}

TEST(ControlEval, GroundTruthRunsReachWithoutTouching) {
  const GroundTruth gt(loadScene(test::bundledScene(3)));
  const model::RobotModel panda = model::RobotModel::panda();
  const robot::EsdfMap map = groundTruthMap(gt);
  ControlEvalOptions o;
  o.pairs = 2;
  o.seed = 11;
  o.mppi.particles = 200;
  const ControlEvalResult r = evaluateControl(gt, panda, map, &map, o);
  ASSERT_EQ(r.runs.size(), 2u);
  EXPECT_EQ(r.max_penetration_cm, 0.0);
  for (const RunResult& run : r.runs) {
    EXPECT_EQ(run.tcp_path.size(), size_t(o.steps) + 1);
    EXPECT_EQ(run.success, run.goal_error_m <= 0.01 && run.max_penetration_m == 0.0);
  }
  EXPECT_GE(r.success_rate_pct, 50.0);
  const nlohmann::json j = r.toJson();
  EXPECT_EQ(j["pairs"], 2);
  EXPECT_EQ(j["runs"].size(), 2u);
}

TEST(ControlEval, AMapThatHidesAnObstacleIsCaughtByTheGroundTruth) {
  // The controller's map is the empty table; the scene has a tall box between start and goal.
  const GroundTruth gt(test::sceneWith(
      R"([{"shape": {"type": "box", "size": [0.08, 0.5, 0.2]}, "position": [0.5, 0.0, 0.0]}])"));
  const GroundTruth empty(test::sceneWith("[]"));
  const model::RobotModel panda = model::RobotModel::panda();
  const robot::EsdfMap blind = groundTruthMap(empty);
  ControlEvalOptions o;
  o.mppi.particles = 200;
  o.guidance = false;
  std::mt19937_64 rng(2);
  // Start in front of the box, goal behind it.
  AdmissiblePose start, goal;
  for (int tries = 0; tries < 200; ++tries) {
    auto a = drawAdmissiblePose(gt, panda, o, rng);
    auto b = drawAdmissiblePose(gt, panda, o, rng);
    if (a && b && a->T_base_tcp.translation().x() < 0.4 && b->T_base_tcp.translation().x() > 0.6 &&
        std::abs(a->T_base_tcp.translation().y()) < 0.15 &&
        std::abs(b->T_base_tcp.translation().y()) < 0.15) {
      start = *a;
      goal = *b;
      break;
    }
  }
  ASSERT_GT(start.q.size(), 0);
  const RunResult r = runReach(gt, panda, blind, start, goal, o);
  EXPECT_GT(r.max_penetration_m, 0.0);
  EXPECT_FALSE(r.success);
}

}  // namespace
}  // namespace ngpmpc::sim
