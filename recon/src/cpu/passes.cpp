// The forward pieces of a pass, shared by training and rendering.
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "cpu/cpu_trainer.h"

namespace ngpmpc::recon::cpu {

int64_t CpuTrainer::marchBatch(RayBatch& b, int64_t rays, int64_t max, float dt_min,
                               int64_t target) const {
  // Each chunk of rays marches into its own arena, so that a ray is marched once at its final
  // step instead of counted first and written after; the arenas are then copied into the batch.
  const int64_t chunks = (rays + kMarchChunk - 1) / kMarchChunk;
  if (int64_t(b.arenas.size()) < chunks) b.arenas.resize(size_t(chunks));
  parallelFor(chunks, [&](int64_t k) {
    RayBatch::MarchArena& a = b.arenas[size_t(k)];
    int64_t used = 0;
    for (int64_t r = k * kMarchChunk; r < std::min(rays, (k + 1) * kMarchChunk); ++r) {
      a.reserve(used + max);
      float step = dt_min;
      int64_t fg = 0, n = 0;
      // A ray through much occupied foreground takes longer steps there, so that it holds
      // about `target` foreground samples: early in training (while the occupancy grid is still
      // mostly full) a batch then holds many more rays, which is what clears empty space.
      for (int round = 0;; ++round) {
        n = occupancy_.march(&b.origin[3 * r], &b.dir[3 * r], b.t_start[r], max, step,
                             &a.unit[3 * used], &a.t[used], &a.dt[used], &fg);
        if (round == 3 || target <= 0 || fg <= target + target / 4) break;
        step *= float(fg) / float(target);
      }
      b.count[r] = n;
      b.step[r] = step;
      used += n;
    }
  });
  // A batch never overflows: the rays whose samples do not all fit are left for later.
  b.offset[0] = 0;
  int64_t kept = 0;
  while (kept < rays && b.offset[kept] + b.count[kept] <= b.sample_capacity) {
    b.offset[kept + 1] = b.offset[kept] + b.count[kept];
    ++kept;
  }
  parallelFor((kept + kMarchChunk - 1) / kMarchChunk, [&](int64_t k) {
    const RayBatch::MarchArena& a = b.arenas[size_t(k)];
    const int64_t r0 = k * kMarchChunk, r1 = std::min(kept, (k + 1) * kMarchChunk);
    const int64_t o = b.offset[r0], n = b.offset[r1] - o;
    std::copy_n(a.unit.begin(), 3 * n, b.unit.begin() + 3 * o);
    std::copy_n(a.t.begin(), n, b.t.begin() + o);
    std::copy_n(a.dt.begin(), n, b.dt.begin() + o);
    for (int64_t r = r0; r < r1; ++r)
      std::fill(&b.ray[b.offset[r]], &b.ray[b.offset[r + 1]], int(r));
  });
  return kept;
}

void CpuTrainer::encodeLevel(int level, const float* unit, int64_t n, float* out) const {
  if (level < active_levels_) {
    encoding_.forwardLevel(level, unit, n, out);
    return;
  }
  const int dims = encoding_.outputDims(), F = encoding_.features();
  for (int64_t s = 0; s < n; ++s)
    for (int f = 0; f < F; ++f) out[s * dims + level * F + f] = 0.f;
}

void CpuTrainer::forwardDensity(RayBatch& b, int64_t samples) const {
  parallelFor(encoding_.levels(),
              [&](int64_t l) { encodeLevel(int(l), b.unit.data(), samples, b.enc.data()); });
  densityMlp(b, samples);
}

void CpuTrainer::densityMlp(RayBatch& b, int64_t samples) const {
  const int64_t blocks = (samples + kBlock - 1) / kBlock;
  parallelFor(blocks, [&](int64_t k) {
    const int64_t s0 = k * kBlock, n = std::min<int64_t>(kBlock, samples - s0);
    density_mlp_.forward(b.enc.middleCols(s0, n), b.geo.middleCols(s0, n), int(n), b.mws[k]);
    for (int64_t s = s0; s < s0 + n; ++s) b.sigma[s] = truncExp(b.geo(0, s));
  });
}

void CpuTrainer::compact(RayBatch& b, int64_t rays, bool keep_all) const {
  const float stop = float(config_.transmittance_stop);
  parallelFor(
      rays,
      [&](int64_t r) {
        if (keep_all) {
          b.kept[r] = b.count[r];
          return;
        }
        float T = 1.f;
        int64_t kept = 0;
        for (int64_t s = b.offset[r]; s < b.offset[r + 1]; ++s) {
          if (T < stop) break;
          T *= std::exp(-b.sigma[s] * b.dt[s]);
          ++kept;
        }
        b.kept[r] = kept;
      },
      64);
  b.kept_offset[0] = 0;
  for (int64_t r = 0; r < rays; ++r) b.kept_offset[r + 1] = b.kept_offset[r] + b.kept[r];
  // The colour MLP's inputs in compacted order, and for backward (not with keep_all, which
  // renders) the kept samples' encodings and the density MLP's activations, so that it need not
  // run again.
  const int geo = density_mlp_.outputs(), layers = keep_all ? 0 : density_mlp_.hiddenLayers();
  parallelFor(
      rays,
      [&](int64_t r) {
        const Eigen::Map<const Eigen::VectorXf> sh(&b.sh[16 * r], 16);
        for (int64_t i = 0; i < b.kept[r]; ++i) {
          const int64_t s = b.offset[r] + i, j = b.kept_offset[r] + i;
          b.src[j] = s;
          if (!keep_all) {
            b.enc_c.col(j) = b.enc.col(s);
            for (int a = 0; a < 3; ++a) b.unit_c[3 * j + a] = b.unit[3 * s + a];
          }
          for (int l = 0; l < layers; ++l)
            b.dws[j / kBlock].hidden[l].col(j % kBlock) =
                b.mws[s / kBlock].hidden[l].col(s % kBlock);
          b.col_in.col(j).head(geo) = b.geo.col(s);
          b.col_in.col(j).tail(16) = sh;
        }
      },
      64);
}

void CpuTrainer::forwardColor(RayBatch& b, int64_t compacted) const {
  const int64_t blocks = (compacted + kBlock - 1) / kBlock;
  parallelFor(blocks, [&](int64_t k) {
    const int64_t s0 = k * kBlock, n = std::min<int64_t>(kBlock, compacted - s0);
    color_mlp_.forward(b.col_in.middleCols(s0, n), b.col_out.middleCols(s0, n), int(n), b.cws[k]);
    b.col_out.middleCols(s0, n) =
        b.col_out.middleCols(s0, n).unaryExpr([](float x) { return sigmoid(x); });
  });
}

void CpuTrainer::composite(RayBatch& b, int64_t rays) const {
  parallelFor(
      rays,
      [&](int64_t r) {
        const int64_t s0 = b.offset[r], j0 = b.kept_offset[r];
        EnvironmentMap::texels(&b.dir[3 * r], &b.bg_index[4 * r], &b.bg_weight[4 * r]);
        background_.colour(&b.bg_index[4 * r], &b.bg_weight[4 * r], &b.bg[3 * r],
                           &b.bg_slope[3 * r]);
        b.t_end[r] = compositeRay(&b.sigma[s0], &b.dt[s0], b.col_out.data() + 3 * j0, b.kept[r],
                                  &b.bg[3 * r], &b.color[3 * r]);
      },
      64);
}

void CpuTrainer::densityBlock(const float* unit, int64_t n, float* sigma, Mlp::Workspace& ws,
                              MatrixXf& enc, MatrixXf& out) const {
  for (int l = 0; l < encoding_.levels(); ++l) encodeLevel(l, unit, n, enc.data());
  densityOfEncoded(enc, n, sigma, ws, out);
}

void CpuTrainer::densityOfEncoded(const Eigen::Ref<const MatrixXf>& enc, int64_t n, float* sigma,
                                  Mlp::Workspace& ws, MatrixXf& out) const {
  density_mlp_.forward(enc, out, int(n), ws);
  for (int64_t s = 0; s < n; ++s) sigma[s] = truncExp(out(0, s));
}

}  // namespace ngpmpc::recon::cpu
