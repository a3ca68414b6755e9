#pragma once
// A dense, axis-aligned float32 grid of samples at voxel centres: the wire and file form of an
// ESDF, and the form every ESDF is converted to before it is queried.

#include <Eigen/Core>
#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <iosfwd>
#include <limits>
#include <string>
#include <vector>

namespace ngpmpc {

/// Where the samples of a dense grid lie. Sample (i, j, k) is at
/// `origin_m + (i, j, k) .* voxel_size_m` in the base frame; i is the slowest index.
struct GridSpec {
  Eigen::Vector3d origin_m = Eigen::Vector3d::Zero();  ///< centre of voxel (0, 0, 0)
  Eigen::Vector3d voxel_size_m = Eigen::Vector3d::Constant(0.01);
  Eigen::Vector3i dims = Eigen::Vector3i::Zero();

  /// The grid whose samples are the centres of the cells of `box_min..box_max` split into
  /// `cells` cells per axis (the metric grid of the scene format is one of these).
  static GridSpec cellCentres(const Eigen::Vector3d& box_min, const Eigen::Vector3d& box_max,
                              const Eigen::Vector3i& cells);
  /// A grid of uniform `voxel_m` covering `box_min..box_max` (cells centred in the box).
  static GridSpec covering(const Eigen::Vector3d& box_min, const Eigen::Vector3d& box_max,
                           double voxel_m);

  int64_t size() const { return int64_t(dims.x()) * dims.y() * dims.z(); }
  int64_t index(int i, int j, int k) const { return (int64_t(i) * dims.y() + j) * dims.z() + k; }
  Eigen::Vector3d point(int i, int j, int k) const {
    return origin_m + Eigen::Vector3d(i, j, k).cwiseProduct(voxel_size_m);
  }
  /// Continuous index coordinate of a base-frame point.
  Eigen::Vector3d toIndex(const Eigen::Vector3d& p_m) const {
    return (p_m - origin_m).cwiseQuotient(voxel_size_m);
  }
  /// Empty string when valid, else what is wrong (field and limit).
  std::string validate() const;
};

/// Samples of a scalar field (metres, negative inside for an ESDF) on a GridSpec.
class DenseGrid {
 public:
  DenseGrid() = default;
  explicit DenseGrid(const GridSpec& spec, float fill = 0.0f);

  const GridSpec& spec() const { return spec_; }
  float& at(int i, int j, int k) { return values_[spec_.index(i, j, k)]; }
  float at(int i, int j, int k) const { return values_[spec_.index(i, j, k)]; }
  std::vector<float>& values() { return values_; }
  const std::vector<float>& values() const { return values_; }

  /// True when `p_m` lies in the box spanned by the first and last sample (inclusive).
  bool contains(const Eigen::Vector3d& p_m) const;
  /// Trilinear interpolation; +infinity outside the grid (the metric convention: no
  /// prediction means predicted free). Index coordinates within 1e-6 of a sample snap to it,
  /// so that a grid queried at its own sample points returns its samples exactly.
  float sample(const Eigen::Vector3d& p_m) const;
  /// Trilinear value and gradient (1/m), false outside the grid.
  bool sampleWithGradient(const Eigen::Vector3d& p_m, float* value,
                          Eigen::Vector3f* gradient) const;

 private:
  GridSpec spec_;
  std::vector<float> values_;
};

/// Dense file form (`.esdf`): the magic "NGPESDF1", dims as 3 x int32, origin and voxel size
/// as 3 x float64 each, then size() float32 values, i slowest, k fastest; little-endian.
void writeDenseGrid(const std::filesystem::path& path, const DenseGrid& grid);
/// Throws std::runtime_error naming the file and the field on a malformed file.
DenseGrid readDenseGrid(const std::filesystem::path& path);
/// The same from a stream (bytes already in memory); `source` names it in the errors.
DenseGrid readDenseGrid(std::istream& in, const std::string& source);

/// The single-precision, unchecked form of DenseGrid::sample for hot loops: trilinear
/// interpolation of `v` (dims `n`, z fastest) at the index coordinate (x, y, z), which the
/// caller keeps within [0, n - 1] on each axis (n >= 2).
inline float trilinearAtIndex(const float* v, const Eigen::Vector3i& n, float x, float y, float z) {
  const int i = std::min(int(x), n.x() - 2), j = std::min(int(y), n.y() - 2),
            k = std::min(int(z), n.z() - 2);
  const float fx = x - float(i), fy = y - float(j), fz = z - float(k);
  const int64_t sy = n.z(), sx = int64_t(n.y()) * n.z();
  const float* c = v + i * sx + j * sy + k;
  const float c00 = c[0] + fz * (c[1] - c[0]), c01 = c[sy] + fz * (c[sy + 1] - c[sy]);
  const float c10 = c[sx] + fz * (c[sx + 1] - c[sx]),
              c11 = c[sx + sy] + fz * (c[sx + sy + 1] - c[sx + sy]);
  const float c0 = c00 + fy * (c01 - c00), c1 = c10 + fy * (c11 - c10);
  return c0 + fx * (c1 - c0);
}

}  // namespace ngpmpc
