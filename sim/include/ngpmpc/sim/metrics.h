#pragma once
// The Table I accuracy metrics of spec/scene-format.md, computed exactly as defined there.

#include <nlohmann/json.hpp>
#include <vector>

#include "ngpmpc/common/dense_grid.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/scene.h"

namespace ngpmpc::sim {

/// One figure of the seed paper's Table I row at 8k steps (its best), by the spec's metric name.
/// A reconstruction is within the paper's row when each of its four figures is at or below.
struct PaperRowEntry {
  const char* metric;
  double value;
};
inline constexpr PaperRowEntry kPaperRow[] = {{"collision_pct", 6.5},
                                              {"misclassification_pct", 0.9},
                                              {"mean_l1_cm", 0.4},
                                              {"max_l1_cm", 2.8}};

/// The 300 x 250 x 90 cell-centre grid over the scene's workspace box.
GridSpec metricGrid(const Scene& scene);

struct AccuracyPoint {
  double threshold_cm;
  double share;  ///< fraction in [0, 1] of the points with |g| <= 5 cm whose error < threshold
};

struct EsdfMetrics {
  int64_t points = 0;               ///< samples of the metric grid
  int64_t occupied_points = 0;      ///< with g < 0
  int64_t near_surface_points = 0;  ///< with |g| <= 5 cm (the L1 population)
  int64_t uncovered_points = 0;     ///< outside the predicted grid (p = +inf)
  int64_t uncovered_near_surface = 0;
  double collision_pct = 0;
  double misclassification_pct = 0;
  /// +inf when a near-surface point is outside the prediction (p = +inf there).
  double mean_l1_cm = 0, max_l1_cm = 0;
  /// The same over the near-surface points that the prediction covers.
  double mean_l1_cm_covered = 0, max_l1_cm_covered = 0;
  std::vector<AccuracyPoint> accuracy_curve;
  double seconds = 0;

  /// JSON with the spec's metric names; infinite values are written as null.
  nlohmann::json toJson() const;
};

/// Compares a prediction with ground truth sampled on `metricGrid` (`truth` must be on that
/// grid). The prediction is read by trilinear interpolation; outside its grid p = +inf.
EsdfMetrics computeEsdfMetrics(const DenseGrid& truth, const DenseGrid& prediction);

/// Where the errors of a prediction lie, per solid of the scene: each point is charged to the
/// solid whose own surface is nearest (GroundTruth::nearestPart).
struct PartErrors {
  std::string name;         ///< the object's name, or "table"
  int64_t collisions = 0;   ///< points with g < 0 and p > 0
  int64_t false_solid = 0;  ///< points with g > 0 and p < 0
  int64_t large_l1 = 0;     ///< near-surface points (|g| <= 5 cm) with |p - g| above 1 cm
  double max_l1_cm = 0;     ///< the largest of those errors (0 when there is none)
};

/// The scene's parts with any error, most misclassified points (collisions plus false solid)
/// first. `truth_grid` is `truth` sampled on metricGrid, as for computeEsdfMetrics.
std::vector<PartErrors> errorsByPart(const GroundTruth& truth, const DenseGrid& truth_grid,
                                     const DenseGrid& prediction);
nlohmann::json toJson(const std::vector<PartErrors>& parts);

}  // namespace ngpmpc::sim
