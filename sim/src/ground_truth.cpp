#include "ngpmpc/sim/ground_truth.h"

#include <tbb/parallel_for.h>

#include <algorithm>
#include <array>

#include "ngpmpc/common/progress.h"

namespace ngpmpc::sim {

double boxSignedDistance(const Eigen::AlignedBox3d& box, const Eigen::Vector3d& p) {
  const Eigen::Vector3d q = (p - box.center()).cwiseAbs() - 0.5 * box.sizes();
  return q.cwiseMax(0.0).norm() + std::min(q.maxCoeff(), 0.0);
}

namespace {

// Depth of a point inside an upright box or cylinder `a` that carries glued objects on its top
// face: the top face is surface only outside their footprints, so under a footprint the
// nearest top-face point lies on the footprint's edge. The sides and the base (unless glued)
// count as usual. The supported objects' walls rise from those same edges, so they are never
// nearer.
double supporterDepth(const SceneObject& a, const std::vector<SceneObject>& objects,
                      const Eigen::Vector3d& p) {
  Footprint f;
  uprightFootprint(a, &f);
  const Eigen::Vector2d xy = p.head<2>();
  double depth = f.depthInside(xy);
  if (!a.gluedBase()) depth = std::min(depth, p.z() - f.base_z);
  const double below_top = f.top_z - p.z();
  double to_top = below_top;
  for (int s : a.supports) {
    Footprint g;
    uprightFootprint(objects[size_t(s)], &g);
    if (g.contains(xy)) {
      to_top = std::hypot(below_top, g.depthInside(xy));
      break;  // footprints on one face are disjoint
    }
  }
  return std::min(depth, to_top);
}

}  // namespace

double GroundTruth::tableDistance(const Eigen::Vector3d& p) const {
  return boxSignedDistance(scene_.table.box(), p);
}

double GroundTruth::signedDistance(const Eigen::Vector3d& p) const {
  double best = tableDistance(p);
  // Visit objects nearest bounds first: the answer then shrinks early and a solid whose bounds
  // are farther away than it cannot lower it, which spares most mesh queries.
  constexpr size_t kSorted = 64;
  const size_t n = scene_.objects.size();
  std::array<std::pair<double, uint32_t>, kSorted> order;
  const size_t m = std::min(n, kSorted);
  for (size_t i = 0; i < m; ++i)
    order[i] = {scene_.objects[i].bounds_base.exteriorDistance(p), uint32_t(i)};
  std::sort(order.begin(), order.begin() + m);
  auto visit = [&](size_t i, double to_bounds) {
    if (to_bounds > 0 && to_bounds >= best) return false;
    const SceneObject& o = scene_.objects[i];
    double d = o.shape->signedDistance(o.T_base_object.inverse() * p,
                                       /*open_base=*/o.gluedBase(), /*bound=*/best);
    if (d < 0 && !o.supports.empty()) d = -supporterDepth(o, scene_.objects, p);
    best = std::min(best, d);
    return true;
  };
  for (size_t k = 0; k < m; ++k)
    if (!visit(order[k].second, order[k].first) && order[k].first > 0) break;
  for (size_t i = m; i < n; ++i) visit(i, scene_.objects[i].bounds_base.exteriorDistance(p));
  return best;
}

int GroundTruth::nearestPart(const Eigen::Vector3d& p) const {
  double best = std::abs(tableDistance(p));
  int part = -1;
  for (size_t i = 0; i < scene_.objects.size(); ++i) {
    const SceneObject& o = scene_.objects[i];
    if (o.bounds_base.exteriorDistance(p) >= best) continue;
    const double d = std::abs(o.shape->signedDistance(o.T_base_object.inverse() * p,
                                                      /*open_base=*/o.gluedBase(), /*bound=*/best));
    if (d < best) {
      best = d;
      part = int(i);
    }
  }
  return part;
}

DenseGrid GroundTruth::evaluate(const GridSpec& spec, Progress* progress) const {
  DenseGrid grid(spec);
  tbb::parallel_for(tbb::blocked_range<int>(0, spec.dims.x()),
                    [&](const tbb::blocked_range<int>& r) {
                      for (int i = r.begin(); i < r.end(); ++i) {
                        for (int j = 0; j < spec.dims.y(); ++j)
                          for (int k = 0; k < spec.dims.z(); ++k)
                            grid.at(i, j, k) = float(signedDistance(spec.point(i, j, k)));
                        if (progress) progress->advance(int64_t(spec.dims.y()) * spec.dims.z());
                      }
                    });
  return grid;
}

}  // namespace ngpmpc::sim
