// Table I metrics: zero against itself, exact accounting of a known shift, coverage rules.

#include <gtest/gtest.h>

#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"
#include "test_scenes.h"

namespace ngpmpc::sim {
namespace {

class MetricsOnBundledScene : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    scene_ = new Scene(loadScene(test::bundledScene(1)));
    truth_ = new DenseGrid(GroundTruth(*scene_).evaluate(metricGrid(*scene_)));
  }
  static void TearDownTestSuite() {
    delete truth_;
    delete scene_;
  }
  static Scene* scene_;
  static DenseGrid* truth_;
};
Scene* MetricsOnBundledScene::scene_ = nullptr;
DenseGrid* MetricsOnBundledScene::truth_ = nullptr;

TEST_F(MetricsOnBundledScene, GroundTruthAgainstItselfIsZeroThroughAVdbFile) {
  const auto path = std::filesystem::temp_directory_path() / "ngpmpc_metrics_self.vdb";
  writeEsdfVdb(path, *truth_);
  const EsdfMetrics m = computeEsdfMetrics(*truth_, readEsdfVdb(path));
  EXPECT_EQ(m.points, 6750000);
  EXPECT_EQ(m.uncovered_points, 0);
  EXPECT_EQ(m.collision_pct, 0.0);
  EXPECT_EQ(m.misclassification_pct, 0.0);
  EXPECT_EQ(m.mean_l1_cm, 0.0);
  EXPECT_EQ(m.max_l1_cm, 0.0);
  ASSERT_EQ(m.accuracy_curve.size(), 50u);
  EXPECT_NEAR(m.accuracy_curve.front().threshold_cm, 0.1, 1e-12);
  EXPECT_NEAR(m.accuracy_curve.back().threshold_cm, 5.0, 1e-12);
  for (const AccuracyPoint& a : m.accuracy_curve) EXPECT_EQ(a.share, 1.0);
}

TEST_F(MetricsOnBundledScene, ShiftByOneCentimetre) {
  DenseGrid shifted = *truth_;
  for (float& v : shifted.values()) v += 0.01f;
  const EsdfMetrics m = computeEsdfMetrics(*truth_, shifted);
  EXPECT_NEAR(m.mean_l1_cm, 1.0, 0.01);
  EXPECT_NEAR(m.max_l1_cm, 1.0, 0.01);
  // Collisions: exactly the occupied points with -1 cm < g < 0. Points within float rounding
  // of g = -1 cm may fall either way; there are at most a handful.
  int64_t occupied = 0, expected = 0, ambiguous = 0;
  for (float g : truth_->values()) {
    if (g < 0) ++occupied;
    if (g < 0 && g > -0.01f) ++expected;
    if (std::abs(g + 0.01f) < 1e-8f) ++ambiguous;
  }
  ASSERT_GT(expected, 1000);
  const double collisions = m.collision_pct / 100.0 * double(occupied);
  EXPECT_NEAR(collisions, double(expected), double(ambiguous) + 1e-6);
  EXPECT_EQ(m.occupied_points, occupied);
  // The accuracy curve steps from 0 to 1 at the 1 cm threshold.
  EXPECT_LT(m.accuracy_curve[8].share, 0.01);   // 0.9 cm
  EXPECT_GT(m.accuracy_curve[10].share, 0.99);  // 1.1 cm
}

TEST_F(MetricsOnBundledScene, ErrorsAreChargedToTheNearestSolid) {
  const GroundTruth truth(*scene_);
  const Eigen::AlignedBox3d& b = scene_->objects[0].bounds_base;
  EXPECT_EQ(truth.nearestPart(Eigen::Vector3d(b.center().x(), b.center().y(), b.max().z() + 0.001)),
            0);
  // A shell 5 mm deep inside object 0 predicted free, a layer 1-5 mm over the bare table
  // predicted solid (errors under 1 cm both), and one point 3 cm off near object 1.
  DenseGrid prediction = *truth_;
  const GridSpec& spec = truth_->spec();
  int64_t shell = 0, layer = 0;
  int64_t far_point = -1;
  for (int i = 0; i < spec.dims.x(); ++i)
    for (int j = 0; j < spec.dims.y(); ++j)
      for (int k = 0; k < spec.dims.z(); ++k) {
        const float g = truth_->at(i, j, k);
        if (std::abs(g) > 0.01f) continue;
        const int part = truth.nearestPart(spec.point(i, j, k));
        if (part == 0 && g < 0 && g > -0.005f) {
          prediction.at(i, j, k) = 0.004f;
          ++shell;
        } else if (part == -1 && g > 0.001f && g < 0.005f) {
          prediction.at(i, j, k) = -0.004f;
          ++layer;
        } else if (part == 1 && g > 0.005f && far_point < 0) {
          prediction.at(i, j, k) = g + 0.03f;
          far_point = spec.index(i, j, k);
        }
      }
  ASSERT_GT(shell, 100);
  ASSERT_GT(layer, 1000);
  ASSERT_GE(far_point, 0);
  const std::vector<PartErrors> parts = errorsByPart(truth, *truth_, prediction);
  ASSERT_EQ(parts.size(), 3u);
  EXPECT_EQ(parts[0].name, "table");  // most misclassified first
  EXPECT_EQ(parts[0].false_solid, layer);
  EXPECT_EQ(parts[0].collisions, 0);
  EXPECT_EQ(parts[1].name, scene_->objects[0].name);
  EXPECT_EQ(parts[1].collisions, shell);
  EXPECT_EQ(parts[1].false_solid, 0);
  EXPECT_EQ(parts[1].large_l1, 0);
  EXPECT_EQ(parts[2].name, scene_->objects[1].name);
  EXPECT_EQ(parts[2].large_l1, 1);
  EXPECT_NEAR(parts[2].max_l1_cm, 3.0, 1e-4);
  EXPECT_EQ(toJson(parts)[2]["large_l1_points"], 1);
}

TEST(Metrics, PointsOutsideThePredictionArePredictedFree) {
  // A small truth grid; the prediction covers only its lower half in x.
  const GridSpec spec = GridSpec::cellCentres({0, 0, 0}, {1, 1, 1}, {10, 10, 10});
  DenseGrid truth(spec, -0.01f);  // everything occupied and near the surface
  GridSpec half = spec;
  half.dims.x() = 5;
  const DenseGrid prediction(half, -0.01f);
  const EsdfMetrics m = computeEsdfMetrics(truth, prediction);
  EXPECT_EQ(m.uncovered_points, 500);
  EXPECT_DOUBLE_EQ(m.collision_pct, 50.0);
  EXPECT_DOUBLE_EQ(m.misclassification_pct, 50.0);
  EXPECT_TRUE(std::isinf(m.mean_l1_cm));
  EXPECT_DOUBLE_EQ(m.mean_l1_cm_covered, 0.0);
  EXPECT_TRUE(m.toJson()["mean_l1_cm"].is_null());
  EXPECT_EQ(m.toJson()["uncovered_points"], 500);
}

TEST(Metrics, MisclassificationCountsBothDirections) {
  const GridSpec spec = GridSpec::cellCentres({0, 0, 0}, {1, 1, 1}, {4, 5, 6});
  DenseGrid truth(spec), prediction(spec);
  for (int64_t n = 0; n < spec.size(); ++n) {
    truth.values()[n] = n % 2 ? 0.02f : -0.02f;
    prediction.values()[n] = n % 3 ? 0.02f : -0.02f;
  }
  int64_t differ = 0, occupied = 0, missed = 0;
  for (int64_t n = 0; n < spec.size(); ++n) {
    differ += (truth.values()[n] > 0) != (prediction.values()[n] > 0);
    occupied += truth.values()[n] < 0;
    missed += truth.values()[n] < 0 && prediction.values()[n] > 0;
  }
  const EsdfMetrics m = computeEsdfMetrics(truth, prediction);
  EXPECT_DOUBLE_EQ(m.misclassification_pct, 100.0 * double(differ) / double(spec.size()));
  EXPECT_DOUBLE_EQ(m.collision_pct, 100.0 * double(missed) / double(occupied));
}

}  // namespace
}  // namespace ngpmpc::sim
