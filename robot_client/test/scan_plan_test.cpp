// The scan planner on the bundled scenes: every view reachable, clear of the conservative prior,
// where the camera is meant to be; the workspace covered by at least three views per cell.

#include <gtest/gtest.h>

#include <filesystem>

#include "ngpmpc/robot/scan_planner.h"
#include "ngpmpc/sim/scene.h"

namespace ngpmpc {
namespace {

class ScanPlanOnScene : public ::testing::TestWithParam<std::string> {};

TEST_P(ScanPlanOnScene, ViewsAreReachableClearAndCoverTheWorkspace) {
  const sim::Scene scene = sim::loadScene(std::filesystem::path(NGPMPC_SOURCE_DIR) / "sim/scenes" /
                                          (GetParam() + ".json"));
  const model::RobotModel model = model::RobotModel::panda();
  const Eigen::AlignedBox3d ws(scene.workspace_min, scene.workspace_max);
  Eigen::VectorXd q0(7);
  q0 << 0, -0.785, 0, -2.356, 0, 1.571, 0.785;
  robot::ScanPlanOptions o;
  const robot::ScanPlan plan = robot::planScan(model, ws, scene.table.top_z, q0, o);
  std::printf("%s: %zu of %d candidate views reachable, coverage %.1f %% (cells seen by >= %d)\n",
              GetParam().c_str(), plan.views.size(), plan.candidates, 100 * plan.coverage,
              o.min_views_per_cell);
  EXPECT_GE(plan.views.size(), 40u);
  EXPECT_GE(plan.coverage, 0.95);
  // The upper corners (the arm's own side of the table included) are seen by enough views.
  for (int c = 0; c < 4; ++c) {
    const Eigen::Vector3d p((c & 1) ? ws.max().x() - 0.015 : ws.min().x() + 0.015,
                            (c & 2) ? ws.max().y() - 0.015 : ws.min().y() + 0.015,
                            ws.min().z() + 0.85 * ws.sizes().z());
    const Eigen::AlignedBox3d cell(p - Eigen::Vector3d::Constant(0.005),
                                   p + Eigen::Vector3d::Constant(0.005));
    robot::ScanPlanOptions one_cell = o;
    one_cell.cell_m = 0.01;
    EXPECT_EQ(robot::scanCoverage(plan.views, cell, one_cell), 1.0)
        << GetParam() << ": corner " << p.transpose();
  }
  // The strip along the base's side, at the height of the goals, is seen from the inside: by
  // three or more cameras at least 10 cm further out than it (not only sideways or from above).
  for (double f : {0.1, 0.3, 0.5, 0.7, 0.9}) {
    const Eigen::Vector3d p(ws.min().x() + 0.03, ws.min().y() + f * ws.sizes().y(),
                            scene.table.top_z + 0.08);
    robot::ScanPlanOptions one_cell = o;
    one_cell.min_views_per_cell = 1;
    int from_inside = 0;
    for (const robot::ScanView& v : plan.views)
      if (const Eigen::Vector3d to = v.T_base_camera.translation() - p;
          to.x() > 0.1 && std::abs(to.y()) < std::tan(35 * M_PI / 180) * to.x() &&
          robot::scanCoverage({v}, Eigen::AlignedBox3d(p, p + Eigen::Vector3d::Constant(1e-3)),
                              one_cell) == 1.0)
        ++from_inside;
    EXPECT_GE(from_inside, 3) << GetParam() << ": near-side point " << p.transpose();
  }
  for (const robot::ScanView& v : plan.views) {
    ASSERT_TRUE(model.withinLimits(v.q));
    EXPECT_GE(robot::priorClearance(model, ws, scene.table.top_z, v.q), o.buffer_m - 1e-9);
    const Eigen::Isometry3d T_cam = model.tipPose(v.q) * o.T_tcp_camera;
    EXPECT_LT((T_cam.translation() - v.T_base_camera.translation()).norm(), 1e-3);
    EXPECT_LT(Eigen::AngleAxisd(T_cam.linear().transpose() * v.T_base_camera.linear()).angle(),
              2e-3);
    // Looking at the workspace: the optical axis passes through it.
    bool through = false;
    for (double t = 0.1; t < 1.5 && !through; t += 0.01)
      through = ws.contains(v.T_base_camera * Eigen::Vector3d(0, 0, t));
    EXPECT_TRUE(through) << v.T_base_camera.translation().transpose();
  }
}

INSTANTIATE_TEST_SUITE_P(Bundled, ScanPlanOnScene,
                         ::testing::Values("tabletop-1", "tabletop-2", "tabletop-3"));

TEST(ScanPlan, CoverageCountsOnlyCellsEnoughViewsSee) {
  robot::ScanPlanOptions o;
  o.min_views_per_cell = 2;
  const Eigen::AlignedBox3d ws(Eigen::Vector3d(0.4, -0.1, 0), Eigen::Vector3d(0.6, 0.1, 0.1));
  robot::ScanView v;
  v.T_base_camera = lookAt({0.5, 0, 0.6}, {0.5, 0, 0.05});
  EXPECT_EQ(robot::scanCoverage({v}, ws, o), 0.0);  // one view: below the required two
  EXPECT_EQ(robot::scanCoverage({v, v}, ws, o), 1.0);
  robot::ScanView away = v;
  away.T_base_camera = lookAt({0.5, 0, 0.6}, {0.5, 0, 1.5});  // looking up
  EXPECT_EQ(robot::scanCoverage({v, away}, ws, o), 0.0);
}

TEST(ScanPlan, BadOptionsNameTheField) {
  robot::ScanPlanOptions o;
  o.elevations_deg = {95};
  EXPECT_NE(o.validate().find("elevations_deg must be within (0, 90]"), std::string::npos);
  o = {};
  o.cell_m = 0;
  EXPECT_NE(o.validate().find("cell_m must be within"), std::string::npos);
  o = {};
  o.corner_elevations_deg = {0};
  EXPECT_NE(o.validate().find("corner_elevations_deg must be within (0, 90]"), std::string::npos);
  o = {};
  o.near_side_elevations_deg = {120};
  EXPECT_NE(o.validate().find("near_side_elevations_deg must be within (0, 90]"),
            std::string::npos);
  o = {};
  o.near_side_views = -1;
  EXPECT_NE(o.validate().find("near_side_views must be in [0, 64]"), std::string::npos);
  const model::RobotModel model = model::RobotModel::panda();
  EXPECT_THROW(robot::planScan(model, Eigen::AlignedBox3d(), 0, Eigen::VectorXd::Zero(7)),
               std::invalid_argument);
  EXPECT_THROW(
      robot::planScan(
          model, Eigen::AlignedBox3d(Eigen::Vector3d(0.3, -0.2, 0), Eigen::Vector3d(0.6, 0.2, 0.2)),
          0, Eigen::VectorXd::Zero(3)),
      std::invalid_argument);
}

}  // namespace
}  // namespace ngpmpc
