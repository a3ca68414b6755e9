#pragma once
// The buffers of one forward and backward pass over a batch of rays (the rays, their marched
// samples, the compacted samples that reach the colour network, and the gradients), sized once
// when the trainer is built (the march arenas grow to the largest chunk seen, then keep their
// size), so that a step after the first few allocates nothing.

#include <algorithm>
#include <cstdint>
#include <vector>

#include "cpu/kernels.h"
#include "ngpmpc/recon/ngp_model.h"

namespace ngpmpc::recon::cpu {

struct RayBatch {
  int64_t ray_capacity = 0, sample_capacity = 0;
  // rays
  std::vector<float> origin, dir, target, t_start, sh, step;
  std::vector<int> frame;
  std::vector<int64_t> count, offset, kept, kept_offset;
  std::vector<float> color, t_end, ray_loss, bg_grad, bg, bg_slope, bg_weight;
  std::vector<int32_t> bg_index;
  // samples
  std::vector<float> unit, t, dt, sigma;
  std::vector<int> ray;
  MatrixXf enc, geo;
  // compacted samples
  std::vector<int64_t> src;
  MatrixXf enc_c, col_in, col_out, d_col_out, d_col_in, d_geo, d_enc;
  std::vector<float> unit_c, d_sigma;
  std::vector<float> d_enc_levels;       // levels x F x compacted: d_enc, one level per block
  std::vector<float> d_xyz;              // levels x 3 x compacted
  std::vector<uint8_t> in_foreground;    // per compacted sample: the poses' gradient needs it
  std::vector<Mlp::Workspace> mws;       // density MLP over the marched samples
  std::vector<Mlp::Workspace> dws, cws;  // density and colour MLPs over the compacted samples
  // Marched samples of one chunk of kMarchChunk rays, in ray order, before they are copied into
  // the batch. Arenas grow to the largest chunk seen and keep their size.
  struct MarchArena {
    std::vector<float> unit, t, dt;
    void reserve(int64_t samples) {
      if (int64_t(t.size()) >= samples) return;
      const size_t n = size_t(std::max<int64_t>(samples, 2 * int64_t(t.size())));
      unit.resize(3 * n);
      t.resize(n);
      dt.resize(n);
    }
  };
  std::vector<MarchArena> arenas;

  void allocate(int64_t rays, int64_t samples, const Mlp& dmlp, const Mlp& cmlp, int enc_dims,
                int levels, bool want_dxyz);
};

}  // namespace ngpmpc::recon::cpu
