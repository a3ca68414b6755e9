#include <gtest/gtest.h>

#include <random>

#include "ngpmpc/robot/esdf_map.h"

namespace ngpmpc::robot {
namespace {

// The exact ESDF of a sphere of radius 5 cm at (0.5, 0, 0.1) on a 5 mm grid.
DenseGrid sphereGrid() {
  const GridSpec spec = GridSpec::covering({0.3, -0.2, 0.0}, {0.7, 0.2, 0.3}, 0.005);
  DenseGrid g(spec);
  for (int i = 0; i < spec.dims.x(); ++i)
    for (int j = 0; j < spec.dims.y(); ++j)
      for (int k = 0; k < spec.dims.z(); ++k)
        g.at(i, j, k) = float((spec.point(i, j, k) - Eigen::Vector3d(0.5, 0, 0.1)).norm() - 0.05);
  return g;
}

TEST(EsdfMap, GradientMatchesFiniteDifferencesAwayFromTheSurface) {
  const EsdfMap map(sphereGrid());
  ASSERT_TRUE(map.valid());
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> u(0, 1);
  int checked = 0;
  for (int n = 0; n < 500; ++n) {
    const Eigen::Vector3d p(0.35 + 0.3 * u(rng), -0.15 + 0.3 * u(rng), 0.02 + 0.25 * u(rng));
    if ((p - Eigen::Vector3d(0.5, 0, 0.1)).norm() < 0.08) continue;
    Eigen::Vector3d g;
    const double d = map.distanceAndGradient(p, &g);
    EXPECT_NEAR(d, (p - Eigen::Vector3d(0.5, 0, 0.1)).norm() - 0.05, 2e-4);
    const double h = 1e-4;
    Eigen::Vector3d fd;
    for (int a = 0; a < 3; ++a) {
      Eigen::Vector3d e = Eigen::Vector3d::Zero();
      e[a] = h;
      fd[a] = (map.distance(p + e) - map.distance(p - e)) / (2 * h);
    }
    EXPECT_LT((g - fd).norm(), 0.05) << p.transpose();
    EXPECT_NEAR(g.norm(), 1.0, 0.05);
    ++checked;
  }
  EXPECT_GT(checked, 200);
}

TEST(EsdfMap, OutsidePolicyExtrapolatesAboveAndIsSolidBelow) {
  const EsdfMap map(sphereGrid());
  const double top = map.topZ();
  const Eigen::Vector3d above(0.5, 0, top + 0.1);
  EXPECT_NEAR(map.distance(above), map.distance({0.5, 0, top}) + 0.1, 1e-6);
  EXPECT_LT(map.distance({0.5, 0.1, -0.02}), 0.0);  // below the floor: the table is solid
}

TEST(EsdfMap, NonFiniteValuesMakeTheMapInvalidAndOccupied) {
  DenseGrid g = sphereGrid();
  g.values()[123] = std::numeric_limits<float>::quiet_NaN();
  const EsdfMap map(g);
  EXPECT_FALSE(map.valid());
  EXPECT_EQ(map.nonFiniteCount(), 1);
  EXPECT_FALSE(EsdfMap().valid());
}

}  // namespace
}  // namespace ngpmpc::robot
