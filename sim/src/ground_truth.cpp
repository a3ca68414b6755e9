#include "ngpmpc/sim/ground_truth.h"

#include <tbb/parallel_for.h>

#include "ngpmpc/common/progress.h"

namespace ngpmpc::sim {

double boxSignedDistance(const Eigen::AlignedBox3d& box, const Eigen::Vector3d& p) {
  const Eigen::Vector3d q = (p - box.center()).cwiseAbs() - 0.5 * box.sizes();
  return q.cwiseMax(0.0).norm() + std::min(q.maxCoeff(), 0.0);
}

double GroundTruth::tableDistance(const Eigen::Vector3d& p) const {
  return boxSignedDistance(scene_.table.box(), p);
}

double GroundTruth::signedDistance(const Eigen::Vector3d& p) const {
  double best = tableDistance(p);
  for (const SceneObject& o : scene_.objects) {
    // A solid whose bounds are farther away than the current answer cannot lower it.
    const double to_bounds = o.bounds_base.exteriorDistance(p);
    if (to_bounds > 0 && to_bounds >= best) continue;
    const Eigen::Vector3d p_object = o.T_base_object.inverse() * p;
    best = std::min(best, o.shape->signedDistance(p_object, /*open_base=*/o.on_table));
  }
  return best;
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
