// Ground truth over whole scenes: union semantics, grids, and the bundled scenes.

#include <gtest/gtest.h>

#include <random>

#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"
#include "test_scenes.h"

namespace ngpmpc::sim {
namespace {

using Eigen::Vector3d;

TEST(GroundTruth, TableIsASolidBox) {
  const GroundTruth gt(test::sceneWith("[]"));
  EXPECT_NEAR(gt.signedDistance({0.5, 0, 0.1}), 0.1, 1e-12);
  EXPECT_NEAR(gt.signedDistance({0.5, 0, -0.01}), -0.01, 1e-12);
  EXPECT_NEAR(gt.signedDistance({0.5, 0, -0.03}), -0.01, 1e-12);  // nearer the underside
  EXPECT_NEAR(gt.signedDistance({1.2, 0, 0.0}), 0.1, 1e-12);      // beside the far edge
}

TEST(GroundTruth, UnionOfObjectsIsTheMinimumOutside) {
  const GroundTruth gt(test::sceneWith(R"([
    {"shape": {"type": "sphere", "radius": 0.03}, "position": [0.4, 0, 0]},
    {"shape": {"type": "sphere", "radius": 0.03}, "position": [0.5, 0, 0]}])"));
  // Midway between the two spheres at their centre height: 2 cm from each.
  EXPECT_NEAR(gt.signedDistance({0.45, 0, 0.03}), 0.02, 1e-12);
  EXPECT_NEAR(gt.signedDistance({0.4, 0, 0.03}), -0.03, 1e-12);
}

TEST(GroundTruth, GridMatchesPointwiseEvaluation) {
  const Scene scene = loadScene(test::bundledScene(3));
  const GroundTruth gt(scene);
  const GridSpec spec = GridSpec::covering(scene.workspace_min, scene.workspace_max, 0.01);
  const DenseGrid grid = gt.evaluate(spec);
  std::mt19937_64 rng(1);
  for (int n = 0; n < 2000; ++n) {
    const int i = int(rng() % spec.dims.x()), j = int(rng() % spec.dims.y()),
              k = int(rng() % spec.dims.z());
    ASSERT_FLOAT_EQ(grid.at(i, j, k), float(gt.signedDistance(spec.point(i, j, k))));
  }
}

TEST(GroundTruth, MeshObjectOnTheTableIsGluedToIt) {
  const Scene scene = loadScene(test::bundledScene(1));
  const GroundTruth gt(scene);
  const SceneObject* hex = nullptr;
  for (const SceneObject& o : scene.objects)
    if (o.name == "hex_container") hex = &o;
  ASSERT_NE(hex, nullptr);
  ASSERT_TRUE(hex->on_table);
  // Just above the base at the axis: the depth is to the sides (apothem 3.9 cm) or the top
  // (5.9 cm), not to the glued base 1 mm below.
  const Vector3d p = hex->T_base_object * Vector3d(0, 0, 0.001);
  EXPECT_NEAR(gt.signedDistance(p), -0.045 * std::cos(M_PI / 6), 1e-6);
}

TEST(GroundTruth, BundledSceneSignsAgreeWithObjectsAndFreeSpace) {
  for (int n = 1; n <= 3; ++n) {
    const Scene scene = loadScene(test::bundledScene(n));
    const GroundTruth gt(scene);
    // High above everything: free, at about the height above the tallest object.
    EXPECT_GT(gt.signedDistance({0.5, 0, 0.5}), 0.25);
    const DenseGrid grid = gt.evaluate(metricGrid(scene));
    int64_t occupied = 0;
    for (float v : grid.values()) occupied += v < 0;
    // About ten household objects fill a few per cent of the workspace.
    const double share = double(occupied) / double(grid.values().size());
    EXPECT_GT(share, 0.01) << scene.name;
    EXPECT_LT(share, 0.15) << scene.name;
  }
}

}  // namespace
}  // namespace ngpmpc::sim
