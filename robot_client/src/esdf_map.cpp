#include "ngpmpc/robot/esdf_map.h"

#include <cmath>

namespace ngpmpc::robot {

EsdfMap::EsdfMap(DenseGrid grid) : grid_(std::move(grid)) {
  for (float& v : grid_.values())
    if (!std::isfinite(v)) {
      v = -1.0f;
      ++non_finite_;
    }
  const GridSpec& s = grid_.spec();
  lo_ = s.origin_m;
  hi_ = s.point(s.dims.x() - 1, s.dims.y() - 1, s.dims.z() - 1);
  top_z_ = hi_.z();
}

double EsdfMap::distance(const Eigen::Vector3d& p) const {
  Eigen::Vector3d g;
  return distanceAndGradient(p, &g);
}

double EsdfMap::distanceAndGradient(const Eigen::Vector3d& p, Eigen::Vector3d* gradient) const {
  const Eigen::Vector3d c = p.cwiseMax(lo_).cwiseMin(hi_);
  float value;
  Eigen::Vector3f g;
  if (!grid_.sampleWithGradient(c, &value, &g)) {
    *gradient = Eigen::Vector3d::UnitZ();
    return -1.0;  // empty map: nothing is known to be free
  }
  const Eigen::Vector3d outside = p - c;
  const double out = outside.norm();
  double d = double(value) + out;
  *gradient = g.cast<double>();
  if (out > 0) *gradient = outside / out;
  if (p.z() < lo_.z()) {
    const double below = p.z() - lo_.z();  // negative
    if (below < d) {
      d = below;
      *gradient = Eigen::Vector3d::UnitZ();
    }
  }
  return d;
}

}  // namespace ngpmpc::robot
