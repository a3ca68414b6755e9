// Stage "haze" (ExtractionOptions::haze_peak_density): solid voxels far from any steep rise of
// density are freed.
#include <vector>

#include "extraction/stages.h"

namespace ngpmpc::recon::extraction {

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
