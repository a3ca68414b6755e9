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
  inv_voxel_ = s.voxel_size_m.cwiseInverse();
  fast_ = !grid_.values().empty() && (s.dims.array() >= 2).all();
}

double EsdfMap::distance(const Eigen::Vector3d& p) const {
  if (!fast_) {
    Eigen::Vector3d g;
    return distanceAndGradient(p, &g);
  }
  // The controller's hot path: trilinear interpolation straight from the samples, the same
  // policy as distanceAndGradient (clamp to the grid, add the distance to it, solid below).
  const Eigen::Vector3d c = p.cwiseMax(lo_).cwiseMin(hi_);
  const Eigen::Vector3d u = (c - lo_).cwiseProduct(inv_voxel_);
  const Eigen::Vector3i& dims = grid_.spec().dims;
  const int i = std::min(int(u.x()), dims.x() - 2), j = std::min(int(u.y()), dims.y() - 2),
            k = std::min(int(u.z()), dims.z() - 2);
  const double tx = u.x() - i, ty = u.y() - j, tz = u.z() - k;
  const float* v = grid_.values().data();
  const int64_t sy = dims.z(), sx = int64_t(dims.y()) * dims.z();
  const int64_t base = i * sx + j * sy + k;
  auto lerp = [](double a, double b, double t) { return a + (b - a) * t; };
  const double c00 = lerp(v[base], v[base + sx], tx), c01 = lerp(v[base + 1], v[base + sx + 1], tx);
  const double c10 = lerp(v[base + sy], v[base + sx + sy], tx);
  const double c11 = lerp(v[base + sy + 1], v[base + sx + sy + 1], tx);
  double d = lerp(lerp(c00, c10, ty), lerp(c01, c11, ty), tz);
  if (c != p) {
    d += (p - c).norm();
    if (p.z() < lo_.z()) d = std::min(d, p.z() - lo_.z());
  }
  return d;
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
