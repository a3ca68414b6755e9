// What the trained field answers: densities at points, rendered rays, the refined poses.
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "cpu/cpu_trainer.h"

namespace ngpmpc::recon::cpu {

void CpuTrainer::density(const float* xyz, int64_t n, float* sigma) const {
  constexpr int64_t kSpan = 64 * kBlock;
  const int64_t spans = (n + kSpan - 1) / kSpan;
  parallelFor(spans, [&](int64_t sp) {
    Mlp::Workspace ws = density_mlp_.makeWorkspace(kBlock, /*for_backward=*/false);
    MatrixXf enc(encoding_.outputDims(), kBlock), out(density_mlp_.outputs(), kBlock);
    std::vector<float> unit(3 * kBlock);
    for (int64_t s0 = sp * kSpan; s0 < std::min(n, (sp + 1) * kSpan); s0 += kBlock) {
      const int64_t m = std::min<int64_t>(kBlock, n - s0);
      for (int64_t i = 0; i < m; ++i) occupancy_.toUnit(xyz + 3 * (s0 + i), &unit[3 * i]);
      densityBlock(unit.data(), m, sigma + s0, ws, enc, out);
    }
  });
}

void CpuTrainer::render(const float* origins, const float* directions, int64_t n, float* rgb,
                        float* depth) const {
  // Rays advance in rounds of a few samples; a ray leaves once its transmittance is below the
  // stop or it has left the grid, so opaque surfaces end the work early.
  constexpr int64_t kRound = 32;
  const int64_t capacity = config_.samples_per_batch;
  RayBatch b;
  b.allocate(capacity / kRound, capacity, density_mlp_, color_mlp_, encoding_.outputDims(),
             encoding_.levels(), false);
  const float stop = float(config_.transmittance_stop);
  std::vector<float> T(n, 1.f), t_next(n), c(3 * n, 0.f);
  for (int64_t i = 0; i < n; ++i) {
    const Eigen::Vector3f d = Eigen::Map<const Eigen::Vector3f>(directions + 3 * i).normalized();
    t_next[i] = occupancy_.rayStart(origins + 3 * i, d.data());
  }
  std::vector<float> dep(n, std::numeric_limits<float>::infinity());
  std::vector<int64_t> alive(n);
  std::iota(alive.begin(), alive.end(), 0);
  while (!alive.empty()) {
    std::vector<int64_t> still;
    for (size_t g0 = 0; g0 < alive.size(); g0 += size_t(b.ray_capacity)) {
      const int64_t group = std::min<int64_t>(b.ray_capacity, int64_t(alive.size() - g0));
      for (int64_t r = 0; r < group; ++r) {
        const int64_t id = alive[g0 + r];
        Eigen::Vector3f d = Eigen::Map<const Eigen::Vector3f>(directions + 3 * id).normalized();
        for (int a = 0; a < 3; ++a) {
          b.origin[3 * r + a] = origins[3 * id + a];
          b.dir[3 * r + a] = d[a];
        }
        sphericalHarmonics16(d.x(), d.y(), d.z(), &b.sh[16 * r]);
        b.t_start[r] = t_next[id];
      }
      const int64_t rays = marchBatch(b, group, kRound, occupancy_.minStep());
      forwardDensity(b, b.offset[rays]);
      // Every marched sample is kept: the transmittance carried from earlier rounds decides.
      compact(b, rays, /*keep_all=*/true);
      forwardColor(b, b.offset[rays]);
      for (int64_t r = 0; r < rays; ++r) {
        const int64_t id = alive[g0 + r];
        float& Tr = T[id];
        for (int64_t s = b.offset[r]; s < b.offset[r + 1]; ++s) {
          const float alpha = 1.f - std::exp(-b.sigma[s] * b.dt[s]);
          for (int a = 0; a < 3; ++a) c[3 * id + a] += Tr * alpha * b.col_out(a, s);
          if (Tr >= 0.5f && Tr * (1 - alpha) < 0.5f) dep[id] = b.t[s];
          Tr *= 1 - alpha;
        }
        if (b.count[r] == kRound && Tr >= stop) {
          const int64_t last = b.offset[r + 1] - 1;
          t_next[id] = b.t[last] + b.dt[last];
          still.push_back(id);
        }
      }
      // Rays that did not fit this group go round again from where they were.
      for (int64_t r = rays; r < group; ++r) still.push_back(alive[g0 + r]);
    }
    alive.swap(still);
  }
  for (int64_t i = 0; i < n; ++i) {
    const Eigen::Vector3f d = Eigen::Map<const Eigen::Vector3f>(directions + 3 * i).normalized();
    int32_t index[4];
    float weight[4], bg[3];
    EnvironmentMap::texels(d.data(), index, weight);
    background_.colour(index, weight, bg, nullptr);
    for (int a = 0; a < 3; ++a) rgb[3 * i + a] = c[3 * i + a] + T[i] * bg[a];
    if (depth) depth[i] = dep[i];
  }
}

std::vector<Eigen::Isometry3d> CpuTrainer::refinedPoses() const {
  std::vector<Eigen::Isometry3d> out;
  for (const Eigen::Isometry3f& T : corrections_.poses()) out.push_back(T.cast<double>());
  return out;
}

}  // namespace ngpmpc::recon::cpu
