// The density rules of the kDensity surface (ExtractionOptions): specks, haze, the table plane
// and the columns under roofs.
#include <cmath>

#include "extraction/stages.h"

namespace ngpmpc::recon::extraction {

// Frees the solid parts of `field` (negative) made of fewer than `min_voxels` face-connected
// voxels that do not reach the grid's bottom face: specks of density in the air. What rests on
// the table is connected to it, and the table fills the grid's bottom (the grid reaches below
// the table top). Returns the number of voxels freed.
int64_t removeSpecks(DenseGrid& field, int64_t min_voxels) {
  const Eigen::Vector3i d = field.spec().dims;
  std::vector<float>& v = field.values();
  std::vector<uint8_t> seen(v.size(), 0);
  std::vector<int64_t> stack, component;
  int64_t freed = 0;
  const int64_t sy = d.z(), sx = int64_t(d.y()) * d.z();
  for (int64_t start = 0; start < int64_t(v.size()); ++start) {
    if (seen[size_t(start)] || v[size_t(start)] >= 0) continue;
    component.clear();
    stack.assign(1, start);
    seen[size_t(start)] = 1;
    bool grounded = false;
    while (!stack.empty()) {
      const int64_t n = stack.back();
      stack.pop_back();
      component.push_back(n);
      const int i = int(n / sx), j = int((n / sy) % d.y()), k = int(n % sy);
      grounded |= k == 0;
      const int64_t next[6] = {i > 0 ? n - sx : -1, i + 1 < d.x() ? n + sx : -1,
                               j > 0 ? n - sy : -1, j + 1 < d.y() ? n + sy : -1,
                               k > 0 ? n - 1 : -1,  k + 1 < d.z() ? n + 1 : -1};
      for (const int64_t m : next)
        if (m >= 0 && !seen[size_t(m)] && v[size_t(m)] < 0) {
          seen[size_t(m)] = 1;
          stack.push_back(m);
        }
    }
    if (grounded || int64_t(component.size()) >= min_voxels) continue;
    for (const int64_t n : component) v[size_t(n)] = -v[size_t(n)];  // free, as far as it was solid
    freed += int64_t(component.size());
  }
  return freed;
}

// The largest value of `v` (dims `d`, z fastest) within `r` voxels along each axis: a cube's
// maximum, as three passes of a windowed maximum along one axis each (2r + 1 reads per voxel
// and pass; r is 10 at the defaults).
std::vector<float> cubeMaximum(const std::vector<float>& v, const Eigen::Vector3i& d, int r) {
  std::vector<float> a = v, b(v.size());
  const int64_t stride[3] = {int64_t(d.y()) * d.z(), d.z(), 1};
  for (int axis = 0; axis < 3; ++axis) {
    const int n = d[axis];
    const int64_t s = stride[axis];
    // Line `line` along `axis` starts at coordinate 0 on that axis.
    tbb::parallel_for(int64_t(0), int64_t(v.size()) / n, [&](int64_t line) {
      const int64_t start = (line / s) * n * s + line % s;
      for (int i = 0; i < n; ++i) {
        float m = a[size_t(start + i * s)];
        for (int k = std::max(0, i - r); k <= std::min(n - 1, i + r); ++k)
          m = std::max(m, a[size_t(start + k * s)]);
        b[size_t(start + i * s)] = m;
      }
    });
    std::swap(a, b);
  }
  return a;
}

constexpr double kTableSkin = 0.003;  // the table's own density falls off within this

// Runs `column(i, j, zp)` over the grid's columns in parallel, zp the plane's height there, and
// sums what it returns.
template <class Column>
int64_t sumOverColumns(const GridSpec& g, const TablePlane& plane, Column column) {
  std::atomic<int64_t> sum{0};
  tbb::parallel_for(0, g.dims.x(), [&](int i) {
    int64_t local = 0;
    for (int j = 0; j < g.dims.y(); ++j) {
      const Eigen::Vector3d p = g.point(i, j, 0);
      local += column(i, j, plane.z(p.x(), p.y()));
    }
    sum += local;
  });
  return sum.load();
}

// Puts the surface of each table-only column of `field` (negative solid) on the plane: see
// ExtractionOptions::table_layer_m. Returns the number of columns changed.
int64_t flattenTable(DenseGrid& field, const DenseGrid& density, const TablePlane& plane,
                     double layer_m, double peak_density) {
  const GridSpec& g = field.spec();
  const int nz = g.dims.z();
  const double vz = g.voxel_size_m.z();
  return sumOverColumns(g, plane, [&](int i, int j, double zp) -> int64_t {
    const int below = int(std::floor((zp - g.origin_m.z()) / vz));  // highest voxel under it
    const int top = int(std::floor((zp + layer_m - g.origin_m.z()) / vz)) + 1;
    if (below < 0 || below + 1 >= nz) return 0;
    // Under the plane is the table, in every column (objects stand on it): weak density
    // there, seen through an object's weak lower walls, must not leave a pocket under it.
    for (int k = 0; k <= below; ++k) {
      float& f = field.at(i, j, k);
      f = std::min({f, float((g.point(i, j, k).z() - zp) / vz), -1e-3f});
    }
    if (top >= nz || field.at(i, j, top) < 0) return 0;
    bool weak = true;
    for (int k = below + 1; k < nz && weak; ++k)
      weak = g.point(i, j, k).z() < zp + kTableSkin || density.at(i, j, k) < peak_density;
    if (!weak) return 0;
    // Linear in the height about the plane: marching cubes then crosses exactly at zp.
    field.at(i, j, below) = std::min(float((g.point(i, j, below).z() - zp) / vz), -1e-3f);
    for (int k = below + 1; k < top; ++k) {
      const float s = std::max(float((g.point(i, j, k).z() - zp) / vz), 1e-3f);
      float& f = field.at(i, j, k);
      f = k == below + 1 ? s : std::max(f, s);
    }
    return 1;
  });
}

// ExtractionOptions::roof_fill_density. Returns the number of voxels made solid.
int64_t solidFloor(DenseGrid& field, double floor_z) {
  const GridSpec& g = field.spec();
  const double voxel = g.voxel_size_m.z();
  int64_t made = 0;
  for (int k = 0; k < g.dims.z(); ++k) {
    // Voxels above the floor (negative below it), within the field's clamp.
    const float d = std::max(-kFieldClamp, float((g.point(0, 0, k).z() - floor_z) / voxel));
    if (d >= kFieldClamp) break;
    for (int i = 0; i < g.dims.x(); ++i)
      for (int j = 0; j < g.dims.y(); ++j) {
        float& f = field.at(i, j, k);
        if (f < d) continue;
        made += f >= 0 && d < 0;
        f = d;
      }
  }
  return made;
}

int64_t fillUnderRoofs(DenseGrid& field, const DenseGrid& density, const TablePlane& plane,
                       double fill_density) {
  const GridSpec& g = field.spec();
  return sumOverColumns(g, plane, [&](int i, int j, double zp) -> int64_t {
    int64_t filled = 0;
    bool roofed = false;
    for (int k = g.dims.z() - 1; k >= 0; --k) {
      const double z = g.point(i, j, k).z();
      if (z <= zp) break;  // the table: flattenTable's business
      float& f = field.at(i, j, k);
      if (f < 0) {
        roofed = roofed || z >= zp + kTableSkin;
      } else if (roofed && density.at(i, j, k) >= fill_density) {
        f = -0.5f;
        ++filled;
      }
    }
    return filled;
  });
}

int64_t freeHaze(DenseGrid& field_grid, const DenseGrid& density, const ExtractionOptions& o) {
  const GridSpec& dspec = density.spec();
  int64_t freed = 0;
  const std::vector<float> peak =
      cubeMaximum(density.values(), dspec.dims,
                  int(std::lround(o.haze_radius_m / dspec.voxel_size_m.minCoeff())));
  for (size_t n = 0; n < peak.size(); ++n)
    if (field_grid.values()[n] < 0 && peak[n] < o.haze_peak_density) {
      field_grid.values()[n] = -field_grid.values()[n];  // free, as far as it was solid
      ++freed;
    }
  return freed;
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
