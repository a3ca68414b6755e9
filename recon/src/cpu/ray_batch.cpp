#include "cpu/ray_batch.h"

namespace ngpmpc::recon::cpu {

void RayBatch::allocate(int64_t rays, int64_t samples, const Mlp& dmlp, const Mlp& cmlp,
                        int enc_dims, int levels, bool want_dxyz) {
  ray_capacity = rays;
  sample_capacity = samples;
  origin.assign(3 * rays, 0);
  dir.assign(3 * rays, 0);
  target.assign(3 * rays, 0);
  t_start.assign(rays, 0);
  step.assign(rays, 0);
  sh.assign(16 * rays, 0);
  frame.assign(rays, 0);
  count.assign(rays, 0);
  offset.assign(rays + 1, 0);
  kept.assign(rays, 0);
  kept_offset.assign(rays + 1, 0);
  color.assign(3 * rays, 0);
  t_end.assign(rays, 0);
  ray_loss.assign(rays, 0);
  bg_grad.assign(3 * rays, 0);
  bg.assign(3 * rays, 0);
  bg_slope.assign(3 * rays, 0);
  bg_weight.assign(4 * rays, 0);
  bg_index.assign(4 * rays, 0);
  unit.assign(3 * samples, 0);
  t.assign(samples, 0);
  dt.assign(samples, 0);
  sigma.assign(samples, 0);
  ray.assign(samples, 0);
  enc.setZero(enc_dims, samples);
  geo.setZero(dmlp.outputs(), samples);
  src.assign(samples, 0);
  enc_c.setZero(enc_dims, samples);
  col_in.setZero(cmlp.inputs(), samples);
  col_out.setZero(3, samples);
  d_col_out.setZero(3, samples);
  d_col_in.setZero(cmlp.inputs(), samples);
  d_geo.setZero(dmlp.outputs(), samples);
  d_enc.setZero(enc_dims, samples);
  d_enc_levels.assign(size_t(enc_dims) * samples, 0.f);
  unit_c.assign(3 * samples, 0);
  d_sigma.assign(samples, 0);
  if (want_dxyz) {
    d_xyz.assign(size_t(levels) * 3 * samples, 0);
    in_foreground.assign(samples, 0);
  }
  const int64_t blocks = (samples + kBlock - 1) / kBlock;
  mws.clear();
  dws.clear();
  cws.clear();
  for (int64_t b = 0; b < blocks; ++b) {
    mws.push_back(dmlp.makeWorkspace(kBlock, /*for_backward=*/false));
    dws.push_back(dmlp.makeWorkspace(kBlock));
    cws.push_back(cmlp.makeWorkspace(kBlock));
  }
}

}  // namespace ngpmpc::recon::cpu
