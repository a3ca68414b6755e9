#include "ngpmpc/common/dense_grid.h"

#include <cmath>
#include <cstring>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace ngpmpc {
namespace {

constexpr char kMagic[8] = {'N', 'G', 'P', 'E', 'S', 'D', 'F', '1'};
// 4096^3 floats would be 256 GiB: any grid beyond this is a corrupt header, not a real map.
constexpr int64_t kMaxSamples = int64_t(1) << 32;

double snap(double x) {
  const double r = std::round(x);
  return std::abs(x - r) < 1e-6 ? r : x;
}

}  // namespace

GridSpec GridSpec::cellCentres(const Eigen::Vector3d& box_min, const Eigen::Vector3d& box_max,
                               const Eigen::Vector3i& cells) {
  GridSpec spec;
  spec.dims = cells;
  spec.voxel_size_m = (box_max - box_min).cwiseQuotient(cells.cast<double>());
  spec.origin_m = box_min + 0.5 * spec.voxel_size_m;
  return spec;
}

GridSpec GridSpec::covering(const Eigen::Vector3d& box_min, const Eigen::Vector3d& box_max,
                            double voxel_m) {
  GridSpec spec;
  const Eigen::Vector3d extent = box_max - box_min;
  for (int a = 0; a < 3; ++a) {
    spec.dims[a] = std::max(1, int(std::ceil(extent[a] / voxel_m - 1e-9)));
  }
  spec.voxel_size_m.setConstant(voxel_m);
  const Eigen::Vector3d covered = spec.dims.cast<double>() * voxel_m;
  spec.origin_m = box_min - 0.5 * (covered - extent) + Eigen::Vector3d::Constant(0.5 * voxel_m);
  return spec;
}

std::string GridSpec::validate() const {
  std::ostringstream err;
  for (int a = 0; a < 3; ++a) {
    if (dims[a] < 1 || dims[a] > 4096) {
      err << "dims[" << a << "] must be in [1, 4096] (got " << dims[a] << ")";
      return err.str();
    }
    if (!(voxel_size_m[a] > 0.0) || !std::isfinite(voxel_size_m[a])) {
      err << "voxel_size_m[" << a << "] must be finite and > 0 (got " << voxel_size_m[a] << ")";
      return err.str();
    }
    if (!std::isfinite(origin_m[a])) {
      err << "origin_m[" << a << "] must be finite";
      return err.str();
    }
  }
  if (size() > kMaxSamples) return "grid has more than 2^32 samples";
  return {};
}

DenseGrid::DenseGrid(const GridSpec& spec, float fill) : spec_(spec), values_(spec.size(), fill) {}

bool DenseGrid::contains(const Eigen::Vector3d& p_m) const {
  const Eigen::Vector3d u = spec_.toIndex(p_m);
  for (int a = 0; a < 3; ++a) {
    const double x = snap(u[a]);
    if (!(x >= 0.0) || x > spec_.dims[a] - 1) return false;
  }
  return true;
}

float DenseGrid::sample(const Eigen::Vector3d& p_m) const {
  float value;
  if (!sampleWithGradient(p_m, &value, nullptr)) return std::numeric_limits<float>::infinity();
  return value;
}

bool DenseGrid::sampleWithGradient(const Eigen::Vector3d& p_m, float* value,
                                   Eigen::Vector3f* gradient) const {
  const Eigen::Vector3d u = spec_.toIndex(p_m);
  int i0[3];
  double t[3];
  for (int a = 0; a < 3; ++a) {
    const double x = snap(u[a]);
    if (!(x >= 0.0) || x > spec_.dims[a] - 1) return false;
    // A single-sample axis interpolates nothing; the last sample interpolates from below.
    i0[a] = std::min(int(std::floor(x)), std::max(spec_.dims[a] - 2, 0));
    t[a] = spec_.dims[a] > 1 ? x - i0[a] : 0.0;
  }
  const int i1[3] = {std::min(i0[0] + 1, spec_.dims[0] - 1), std::min(i0[1] + 1, spec_.dims[1] - 1),
                     std::min(i0[2] + 1, spec_.dims[2] - 1)};
  double c[2][2][2];
  for (int a = 0; a < 2; ++a)
    for (int b = 0; b < 2; ++b)
      for (int d = 0; d < 2; ++d)
        c[a][b][d] = at(a ? i1[0] : i0[0], b ? i1[1] : i0[1], d ? i1[2] : i0[2]);
  const double tx = t[0], ty = t[1], tz = t[2];
  auto lerp = [](double a, double b, double s) { return a + (b - a) * s; };
  const double c00 = lerp(c[0][0][0], c[1][0][0], tx), c01 = lerp(c[0][0][1], c[1][0][1], tx);
  const double c10 = lerp(c[0][1][0], c[1][1][0], tx), c11 = lerp(c[0][1][1], c[1][1][1], tx);
  const double c0 = lerp(c00, c10, ty), c1 = lerp(c01, c11, ty);
  *value = float(lerp(c0, c1, tz));
  if (gradient) {
    const double gx = lerp(lerp(c[1][0][0] - c[0][0][0], c[1][1][0] - c[0][1][0], ty),
                           lerp(c[1][0][1] - c[0][0][1], c[1][1][1] - c[0][1][1], ty), tz);
    const double gy = lerp(lerp(c[0][1][0] - c[0][0][0], c[1][1][0] - c[1][0][0], tx),
                           lerp(c[0][1][1] - c[0][0][1], c[1][1][1] - c[1][0][1], tx), tz);
    const double gz = c1 - c0;
    *gradient =
        Eigen::Vector3f(float(gx / spec_.voxel_size_m.x()), float(gy / spec_.voxel_size_m.y()),
                        float(gz / spec_.voxel_size_m.z()));
  }
  return true;
}

void writeDenseGrid(const std::filesystem::path& path, const DenseGrid& grid) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw std::runtime_error(path.string() + ": cannot open for writing");
  const GridSpec& s = grid.spec();
  out.write(kMagic, sizeof(kMagic));
  const int32_t dims[3] = {s.dims.x(), s.dims.y(), s.dims.z()};
  out.write(reinterpret_cast<const char*>(dims), sizeof(dims));
  out.write(reinterpret_cast<const char*>(s.origin_m.data()), 3 * sizeof(double));
  out.write(reinterpret_cast<const char*>(s.voxel_size_m.data()), 3 * sizeof(double));
  out.write(reinterpret_cast<const char*>(grid.values().data()),
            std::streamsize(grid.values().size() * sizeof(float)));
  out.close();  // the last buffered bytes: a full disk shows here
  if (!out) throw std::runtime_error(path.string() + ": write failed");
}

DenseGrid readDenseGrid(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path.string() + ": cannot open");
  return readDenseGrid(in, path.string());
}

DenseGrid readDenseGrid(std::istream& in, const std::string& source) {
  char magic[8];
  in.read(magic, sizeof(magic));
  if (!in || std::memcmp(magic, kMagic, sizeof(kMagic)) != 0)
    throw std::runtime_error(source + ": not a dense ESDF file (magic must be NGPESDF1)");
  int32_t dims[3];
  GridSpec spec;
  in.read(reinterpret_cast<char*>(dims), sizeof(dims));
  in.read(reinterpret_cast<char*>(spec.origin_m.data()), 3 * sizeof(double));
  in.read(reinterpret_cast<char*>(spec.voxel_size_m.data()), 3 * sizeof(double));
  if (!in) throw std::runtime_error(source + ": truncated header");
  spec.dims = Eigen::Vector3i(dims[0], dims[1], dims[2]);
  if (const std::string err = spec.validate(); !err.empty())
    throw std::runtime_error(source + ": " + err);
  DenseGrid grid(spec);
  in.read(reinterpret_cast<char*>(grid.values().data()),
          std::streamsize(grid.values().size() * sizeof(float)));
  if (!in)
    throw std::runtime_error(source + ": truncated data (expected " + std::to_string(spec.size()) +
                             " float32 values)");
  for (size_t n = 0; n < grid.values().size(); ++n) {
    if (!std::isfinite(grid.values()[n]))
      throw std::runtime_error(source + ": value " + std::to_string(n) +
                               " is not finite (an ESDF holds finite distances only)");
  }
  return grid;
}

}  // namespace ngpmpc
