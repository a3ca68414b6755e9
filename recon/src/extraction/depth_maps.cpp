// Depth maps of a density grid from the training cameras (SurfaceSource::kDepth and floater
// carving): a march through the trilinearly interpolated density with empty-space skipping.
#include <limits>
#include <stdexcept>

#include "extraction/stages.h"

namespace ngpmpc::recon {
namespace {

// Ray parameters where a ray enters and leaves the box [lo, hi] (index coordinates).
inline bool slab(const Eigen::Vector3f& o, const Eigen::Vector3f& inv_d, const Eigen::Vector3f& lo,
                 const Eigen::Vector3f& hi, float* t0, float* t1) {
  float a = 0, b = std::numeric_limits<float>::infinity();
  for (int k = 0; k < 3; ++k) {
    float ta = (lo[k] - o[k]) * inv_d[k], tb = (hi[k] - o[k]) * inv_d[k];
    if (ta > tb) std::swap(ta, tb);
    if (std::isnan(ta) || std::isnan(tb)) continue;  // parallel and on the boundary
    a = std::max(a, ta);
    b = std::min(b, tb);
  }
  *t0 = a;
  *t1 = b;
  return a < b;
}

constexpr int kBlock = 8;  // voxels per side of the empty-space-skipping blocks

}  // namespace

DepthMaps renderDepthMaps(const DenseGrid& density, const CameraIntrinsics& camera,
                          const std::vector<Eigen::Isometry3d>& poses, double scale,
                          double transmittance) {
  if (!(scale > 0 && scale <= 1))
    throw std::invalid_argument("depth_map_scale must be in (0, 1], got " + std::to_string(scale));
  if (!(transmittance > 0 && transmittance < 1))
    throw std::invalid_argument("surface_transmittance must be in (0, 1), got " +
                                std::to_string(transmittance));
  const GridSpec& g = density.spec();
  if (g.dims.minCoeff() < 2) throw std::invalid_argument("density grid: fewer than 2 samples");
  if ((g.voxel_size_m.array() != g.voxel_size_m.x()).any())
    throw std::invalid_argument("density grid: voxels must be cubes");
  DepthMaps maps;
  maps.width = std::max(1, int(std::lround(camera.width * scale)));
  maps.height = std::max(1, int(std::lround(camera.height * scale)));
  maps.fx = camera.fx * scale;
  maps.fy = camera.fy * scale;
  maps.cx = (camera.cx + 0.5) * scale - 0.5;
  maps.cy = (camera.cy + 0.5) * scale - 0.5;
  maps.range_m.resize(poses.size());

  // The largest density each block of cells can interpolate to: where it is tiny, the march
  // steps over the block at once and adds that bound to the optical depth (never less).
  const Eigen::Vector3i n = g.dims;
  const Eigen::Vector3i nb = (n.array() - 2) / kBlock + 1;
  std::vector<float> block_max(size_t(nb.prod()), 0.f);
  const float* v = density.values().data();
  tbb::parallel_for(0, nb.x(), [&](int bi) {
    for (int bj = 0; bj < nb.y(); ++bj)
      for (int bk = 0; bk < nb.z(); ++bk) {
        float m = 0;
        for (int i = bi * kBlock; i <= std::min((bi + 1) * kBlock, n.x() - 1); ++i)
          for (int j = bj * kBlock; j <= std::min((bj + 1) * kBlock, n.y() - 1); ++j)
            for (int k = bk * kBlock; k <= std::min((bk + 1) * kBlock, n.z() - 1); ++k)
              m = std::max(m, v[g.index(i, j, k)]);
        block_max[(size_t(bi) * nb.y() + bj) * nb.z() + bk] = m;
      }
  });

  const float voxel = float(g.voxel_size_m.x());
  const float step = 0.5f;                                   // index units: half a voxel
  const float target = -std::log(float(transmittance));      // optical depth of the surface
  const float skip_below = 0.01f / (kBlock * 1.8f * voxel);  // 1/m: < 0.01 per block
  const Eigen::Vector3f lo = Eigen::Vector3f::Zero(), hi = (n.array() - 1).cast<float>();
  Progress progress("depth maps", int64_t(poses.size()), "views");
  tbb::parallel_for(size_t(0), poses.size(), [&](size_t view) {
    std::vector<float>& out = maps.range_m[view];
    out.assign(size_t(maps.width) * maps.height, std::numeric_limits<float>::infinity());
    const Eigen::Matrix3f R = poses[view].linear().cast<float>();
    // The ray in index coordinates: origin and direction scaled by 1 / voxel, so that the ray
    // parameter stays a distance in index units (voxels).
    const Eigen::Vector3f o =
        ((poses[view].translation() - g.origin_m) / double(voxel)).cast<float>();
    for (int b = 0; b < maps.height; ++b)
      for (int a = 0; a < maps.width; ++a) {
        const Eigen::Vector3f d =
            (R * Eigen::Vector3f(float((a - maps.cx) / maps.fx), float((b - maps.cy) / maps.fy), 1))
                .normalized();
        const Eigen::Vector3f inv_d = d.cwiseInverse();
        float t, t_end;
        if (!slab(o, inv_d, lo, hi, &t, &t_end)) continue;
        float tau = 0;
        float hit = std::numeric_limits<float>::infinity();
        while (t < t_end) {
          const Eigen::Vector3f p = o + t * d;
          const Eigen::Vector3i bc =
              (p / float(kBlock)).cast<int>().cwiseMax(0).cwiseMin(nb - Eigen::Vector3i::Ones());
          const float bmax = block_max[(size_t(bc.x()) * nb.y() + bc.y()) * nb.z() + bc.z()];
          if (bmax < skip_below) {
            float b0, b1;
            const Eigen::Vector3f blo = (bc * kBlock).cast<float>();
            slab(o, inv_d, blo, blo + Eigen::Vector3f::Constant(float(kBlock)), &b0, &b1);
            const float len = std::max(std::min(b1, t_end) - t, 1e-3f);
            if (tau + bmax * len * voxel >= target) {
              hit = t + (target - tau) / (bmax * voxel);
              break;
            }
            tau += bmax * len * voxel;
            t += len;
            continue;
          }
          const float tm = std::min(t + 0.5f * step, t_end);
          const Eigen::Vector3f q = (o + tm * d).cwiseMax(lo).cwiseMin(hi);
          const float sigma = std::max(0.f, trilinearAtIndex(v, n, q.x(), q.y(), q.z()));
          const float h = std::min(step, t_end - t);
          if (tau + sigma * h * voxel >= target) {
            hit = t + (target - tau) / (sigma * voxel);
            break;
          }
          tau += sigma * h * voxel;
          t += h;
        }
        out[size_t(b) * maps.width + a] = hit * voxel;
      }
    progress.advance();
  });
  progress.finish();
  return maps;
}

}  // namespace ngpmpc::recon
