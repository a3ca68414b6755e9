#include "ngpmpc/sim/metrics.h"

#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <limits>

namespace ngpmpc::sim {
namespace {

constexpr double kNearSurfaceM = 0.05;
constexpr int kCurveSteps = 50;  // 0.1 cm to 5 cm in 0.1 cm steps

int sign(double x) { return (x > 0) - (x < 0); }

struct Tally {
  int64_t occupied = 0, collisions = 0, misclassified = 0, near = 0, uncovered = 0,
          uncovered_near = 0;
  double l1_sum = 0, l1_max = 0;
  int64_t l1_count = 0;
  std::array<int64_t, kCurveSteps> below{};

  void join(const Tally& o) {
    occupied += o.occupied;
    collisions += o.collisions;
    misclassified += o.misclassified;
    near += o.near;
    uncovered += o.uncovered;
    uncovered_near += o.uncovered_near;
    l1_sum += o.l1_sum;
    l1_max = std::max(l1_max, o.l1_max);
    l1_count += o.l1_count;
    for (int t = 0; t < kCurveSteps; ++t) below[t] += o.below[t];
  }
};

nlohmann::json finiteOrNull(double x) {
  return std::isfinite(x) ? nlohmann::json(x) : nlohmann::json();
}

}  // namespace

GridSpec metricGrid(const Scene& scene) {
  return GridSpec::cellCentres(scene.workspace_min, scene.workspace_max,
                               Eigen::Vector3i(300, 250, 90));
}

EsdfMetrics computeEsdfMetrics(const DenseGrid& truth, const DenseGrid& prediction) {
  const auto start = std::chrono::steady_clock::now();
  const GridSpec& spec = truth.spec();
  const Tally total = tbb::parallel_reduce(
      tbb::blocked_range<int>(0, spec.dims.x()), Tally{},
      [&](const tbb::blocked_range<int>& r, Tally tally) {
        for (int i = r.begin(); i < r.end(); ++i)
          for (int j = 0; j < spec.dims.y(); ++j)
            for (int k = 0; k < spec.dims.z(); ++k) {
              const double g = truth.at(i, j, k);
              const double p = prediction.sample(spec.point(i, j, k));
              const bool covered = std::isfinite(p);
              if (!covered) ++tally.uncovered;
              if (g < 0) {
                ++tally.occupied;
                if (p > 0) ++tally.collisions;
              }
              if (sign(p) != sign(g)) ++tally.misclassified;
              if (std::abs(g) <= kNearSurfaceM) {
                ++tally.near;
                if (!covered) {
                  ++tally.uncovered_near;
                  continue;
                }
                const double err = std::abs(p - g);
                tally.l1_sum += err;
                tally.l1_max = std::max(tally.l1_max, err);
                ++tally.l1_count;
                for (int t = 0; t < kCurveSteps; ++t)
                  if (err * 100.0 < 0.1 * (t + 1)) ++tally.below[t];
              }
            }
        return tally;
      },
      [](Tally a, const Tally& b) {
        a.join(b);
        return a;
      });

  EsdfMetrics m;
  m.points = spec.size();
  m.occupied_points = total.occupied;
  m.near_surface_points = total.near;
  m.uncovered_points = total.uncovered;
  m.uncovered_near_surface = total.uncovered_near;
  m.collision_pct =
      total.occupied ? 100.0 * double(total.collisions) / double(total.occupied) : 0.0;
  m.misclassification_pct = 100.0 * double(total.misclassified) / double(m.points);
  m.mean_l1_cm_covered = total.l1_count ? 100.0 * total.l1_sum / double(total.l1_count) : 0.0;
  m.max_l1_cm_covered = 100.0 * total.l1_max;
  const double inf = std::numeric_limits<double>::infinity();
  m.mean_l1_cm = total.uncovered_near ? inf : m.mean_l1_cm_covered;
  m.max_l1_cm = total.uncovered_near ? inf : m.max_l1_cm_covered;
  for (int t = 0; t < kCurveSteps; ++t)
    m.accuracy_curve.push_back(
        {0.1 * (t + 1), total.near ? double(total.below[t]) / double(total.near) : 1.0});
  m.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return m;
}

std::vector<PartErrors> errorsByPart(const GroundTruth& truth, const DenseGrid& truth_grid,
                                     const DenseGrid& prediction) {
  constexpr double kLargeL1M = 0.01;
  const GridSpec& spec = truth_grid.spec();
  const size_t n = truth.scene().objects.size() + 1;  // the last is the table
  const std::vector<PartErrors> none(n);
  tbb::enumerable_thread_specific<std::vector<PartErrors>> local(none);
  tbb::parallel_for(0, spec.dims.x(), [&](int i) {
    std::vector<PartErrors>& parts = local.local();
    for (int j = 0; j < spec.dims.y(); ++j)
      for (int k = 0; k < spec.dims.z(); ++k) {
        const double g = truth_grid.at(i, j, k);
        const Eigen::Vector3d x = spec.point(i, j, k);
        const double p = prediction.sample(x);
        const bool collision = g < 0 && p > 0, false_solid = g > 0 && p < 0;
        const double err = std::abs(g) <= kNearSurfaceM ? std::abs(p - g) : 0.0;
        const bool large = err > kLargeL1M;  // +inf (uncovered) included
        if (!collision && !false_solid && !large) continue;
        const int part = truth.nearestPart(x);
        PartErrors& e = parts[part < 0 ? n - 1 : size_t(part)];
        e.collisions += collision;
        e.false_solid += false_solid;
        if (large) {
          ++e.large_l1;
          e.max_l1_cm = std::max(e.max_l1_cm, 100.0 * err);
        }
      }
  });
  std::vector<PartErrors> total(n);
  for (size_t m = 0; m < n; ++m)
    total[m].name = m + 1 < n ? truth.scene().objects[m].name : "table";
  for (const std::vector<PartErrors>& parts : local)
    for (size_t m = 0; m < n; ++m) {
      total[m].collisions += parts[m].collisions;
      total[m].false_solid += parts[m].false_solid;
      total[m].large_l1 += parts[m].large_l1;
      total[m].max_l1_cm = std::max(total[m].max_l1_cm, parts[m].max_l1_cm);
    }
  std::erase_if(total, [](const PartErrors& e) {
    return e.collisions == 0 && e.false_solid == 0 && e.large_l1 == 0;
  });
  std::stable_sort(total.begin(), total.end(), [](const PartErrors& a, const PartErrors& b) {
    return a.collisions + a.false_solid > b.collisions + b.false_solid;
  });
  return total;
}

nlohmann::json toJson(const std::vector<PartErrors>& parts) {
  nlohmann::json j = nlohmann::json::array();
  for (const PartErrors& e : parts)
    j.push_back({{"name", e.name},
                 {"collision_points", e.collisions},
                 {"false_solid_points", e.false_solid},
                 {"large_l1_points", e.large_l1},
                 {"max_l1_cm", finiteOrNull(e.max_l1_cm)}});
  return j;
}

nlohmann::json EsdfMetrics::toJson() const {
  nlohmann::json curve = nlohmann::json::array();
  for (const AccuracyPoint& a : accuracy_curve)
    curve.push_back({{"threshold_cm", a.threshold_cm}, {"share", a.share}});
  return {{"collision_pct", collision_pct},
          {"misclassification_pct", misclassification_pct},
          {"mean_l1_cm", finiteOrNull(mean_l1_cm)},
          {"max_l1_cm", finiteOrNull(max_l1_cm)},
          {"mean_l1_cm_covered", mean_l1_cm_covered},
          {"max_l1_cm_covered", max_l1_cm_covered},
          {"accuracy_curve", curve},
          {"points", points},
          {"occupied_points", occupied_points},
          {"near_surface_points", near_surface_points},
          {"uncovered_points", uncovered_points},
          {"uncovered_near_surface_points", uncovered_near_surface},
          {"seconds", seconds}};
}

}  // namespace ngpmpc::sim
