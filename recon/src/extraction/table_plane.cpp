// Stages "table plane" (fitTablePlane) and "table layer" (ExtractionOptions::table_layer_m):
// the table top fitted to the density, and table-only columns put on it.
#include <cmath>
#include <vector>

#include "extraction/stages.h"

namespace ngpmpc::recon::extraction {

// Puts the surface of each table-only column of `field` (negative solid) on the plane: see
// ExtractionOptions::table_layer_m. Returns the number of columns changed.
int64_t flattenTable(DenseGrid& field, const DenseGrid& density, const TablePlane& plane,
                     const TablePlane& ridge, double layer_m, double peak_density,
                     double clearance_m) {
  const GridSpec& g = field.spec();
  const int nx = g.dims.x(), ny = g.dims.y(), nz = g.dims.z();
  const double vz = g.voxel_size_m.z();
  // The highest voxel under the plane, and the first one over the layer.
  const auto below = [&](double zp) { return int(std::floor((zp - g.origin_m.z()) / vz)); };
  const auto top = [&](double zp) {
    return int(std::floor((zp + layer_m - g.origin_m.z()) / vz)) + 1;
  };
  // 1 where a column holds more than the table and haze (an object, or no room for the layer).
  std::vector<float> held(size_t(nx) * ny, 1.f);
  sumOverColumns(g, plane, [&](int i, int j, double zp) -> int64_t {
    const Eigen::Vector3d column = g.point(i, j, 0);
    const double skin = std::max(zp, ridge.z(column.x(), column.y())) + kTableSkin;
    const int kb = below(zp), kt = top(zp);
    if (kb < 0 || kb + 1 >= nz) return 0;
    // Under the plane is the table, in every column (objects stand on it): weak density
    // there, seen through an object's weak lower walls, must not leave a pocket under it.
    for (int k = 0; k <= kb; ++k) {
      float& f = field.at(i, j, k);
      f = std::min({f, float((g.point(i, j, k).z() - zp) / vz), -1e-3f});
    }
    if (kt >= nz || field.at(i, j, kt) < 0) return 0;
    bool weak = true;
    for (int k = kb + 1; k < nz && weak; ++k)
      weak = g.point(i, j, k).z() < skin || density.at(i, j, k) < peak_density;
    held[size_t(i) * ny + j] = weak ? 0.f : 1.f;
    return 0;
  });
  // With a clearance, a column is flattened only when no column that near is held (the
  // columns' square maximum; the grid's voxels are cubes).
  const int r = int(std::ceil(clearance_m / g.voxel_size_m.x() - 1e-9));
  if (r > 0) held = cubeMaximum(held, Eigen::Vector3i(nx, ny, 1), r);
  return sumOverColumns(g, plane, [&](int i, int j, double zp) -> int64_t {
    if (held[size_t(i) * ny + j] > 0) return 0;
    const int kb = below(zp), kt = top(zp);
    // Linear in the height about the plane: marching cubes then crosses exactly at zp.
    field.at(i, j, kb) = std::min(float((g.point(i, j, kb).z() - zp) / vz), -1e-3f);
    for (int k = kb + 1; k < kt; ++k) {
      const float s = std::max(float((g.point(i, j, k).z() - zp) / vz), 1e-3f);
      float& f = field.at(i, j, k);
      f = k == kb + 1 ? s : std::max(f, s);
    }
    return 1;
  });
}

}  // namespace ngpmpc::recon::extraction

namespace ngpmpc::recon {

using extraction::kTableSkin;

TablePlane fitTablePlane(const DenseGrid& density, const Eigen::AlignedBox3d& workspace,
                         double min_peak_density) {
  const GridSpec& g = density.spec();
  const double vz = g.voxel_size_m.z();
  const int k0 = std::max(0, int(std::ceil((workspace.min().z() - 0.02 - g.origin_m.z()) / vz)));
  const int k1 =
      std::min(g.dims.z() - 1, int(std::floor((workspace.min().z() + 0.03 - g.origin_m.z()) / vz)));
  TablePlane plane;
  if (k1 - k0 < 2) return plane;
  // Peak heights of the columns over the workspace.
  std::vector<Eigen::Vector3d> peaks;
  int64_t columns = 0;
  for (int i = 0; i < g.dims.x(); ++i)
    for (int j = 0; j < g.dims.y(); ++j) {
      const Eigen::Vector3d p = g.point(i, j, 0);
      if (p.x() < workspace.min().x() || p.x() > workspace.max().x() ||
          p.y() < workspace.min().y() || p.y() > workspace.max().y())
        continue;
      int km = k0;
      for (int k = k0; k <= k1; ++k)
        if (density.at(i, j, k) >= density.at(i, j, km)) km = k;  // ties: the highest
      ++columns;
      const double peak = density.at(i, j, km);
      // A peak on the window's edge is no table top: a solid reaching out of it (an object),
      // or nothing but the table's inside.
      if (!(peak >= min_peak_density && peak > 0) || km == k0 || km == k1) continue;
      const double a = std::log(std::max(double(density.at(i, j, km - 1)), 1e-12)),
                   b = std::log(peak),
                   c = std::log(std::max(double(density.at(i, j, km + 1)), 1e-12));
      double offset = 0;
      if (a >= b - std::log(1.1))
        offset = 0.5;  // a plateau (solid below): its top edge
      else if (a - 2 * b + c < 0)
        offset = std::clamp(0.5 * (a - c) / (a - 2 * b + c), -0.5, 0.5);
      peaks.emplace_back(p.x(), p.y(), g.origin_m.z() + (km + offset) * vz);
    }
  if (peaks.empty()) return plane;
  // The mode of the heights (1 mm bins), then least squares about it.
  const double lo = g.origin_m.z() + k0 * vz;
  std::vector<int> histogram(size_t(std::ceil((k1 - k0 + 1) * vz / 0.001)) + 1, 0);
  for (const Eigen::Vector3d& q : peaks)
    ++histogram[std::clamp(size_t(std::max(0.0, (q.z() - lo) / 0.001)), size_t(0),
                           histogram.size() - 1)];
  const size_t mode =
      size_t(std::max_element(histogram.begin(), histogram.end()) - histogram.begin());
  plane.a = lo + (double(mode) + 0.5) * 0.001;
  int64_t inliers = 0;
  double sum_sq = 0;
  for (const double band : {0.004, 0.004, 0.0025, 0.0025}) {
    Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
    Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
    for (const Eigen::Vector3d& q : peaks)
      if (std::abs(q.z() - plane.z(q.x(), q.y())) < band) {
        const Eigen::Vector3d row(1, q.x(), q.y());
        A += row * row.transpose();
        rhs += row * q.z();
      }
    if (A(0, 0) < 3) return TablePlane{};
    const Eigen::Vector3d coef = A.ldlt().solve(rhs);
    plane.a = coef.x();
    plane.b = coef.y();
    plane.c = coef.z();
  }
  for (const Eigen::Vector3d& q : peaks) {
    const double r = q.z() - plane.z(q.x(), q.y());
    if (std::abs(r) < 0.0025) {
      ++inliers;
      sum_sq += r * r;
    }
  }
  plane.support = double(inliers) / double(columns);
  plane.rms_m = inliers ? std::sqrt(sum_sq / double(inliers)) : 0.0;
  // A table under a robot is level within a few degrees; a steep "plane" is something else.
  plane.found = plane.support >= 0.2 && std::abs(plane.b) <= 0.2 && std::abs(plane.c) <= 0.2;
  return plane;
}

}  // namespace ngpmpc::recon
