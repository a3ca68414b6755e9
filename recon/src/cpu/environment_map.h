#pragma once
// The background of the CPU trainer: what a ray sees once it leaves the last cascade, a colour
// per direction from a latitude-longitude texture of logits with bilinear lookup (instant-ngp's
// learned environment map). The room far behind the table then costs no samples and needs no
// floaters in the workspace to explain it.

#include <cmath>
#include <cstdint>
#include <vector>

#include "cpu/kernels.h"
#include "ngpmpc/recon/ngp_model.h"

namespace ngpmpc::recon::cpu {

struct EnvironmentMap {
  static constexpr int kWidth = 64, kHeight = 32;
  std::vector<float> logits = std::vector<float>(3 * kWidth * kHeight, 0.f);
  DenseAdam adam{3 * kWidth * kHeight};
  std::vector<float> grad = std::vector<float>(3 * kWidth * kHeight, 0.f);

  // The four texels around direction d and their weights.
  static void texels(const float* d, int32_t* index, float* weight) {
    const float phi = std::atan2(d[1], d[0]);                    // [-pi, pi]
    const float theta = std::acos(std::clamp(d[2], -1.f, 1.f));  // [0, pi]
    const float u = (phi + float(M_PI)) * (kWidth / (2 * float(M_PI))) - 0.5f;
    const float v = std::clamp(theta * (kHeight / float(M_PI)) - 0.5f, 0.f, kHeight - 1.f);
    const float fu = std::floor(u), fv = std::min(std::floor(v), kHeight - 2.f);
    const float au = u - fu, av = v - fv;
    const int u0 = (int(fu) % kWidth + kWidth) % kWidth, u1 = (u0 + 1) % kWidth;
    const int v0 = int(fv), v1 = v0 + 1;
    index[0] = v0 * kWidth + u0;
    index[1] = v0 * kWidth + u1;
    index[2] = v1 * kWidth + u0;
    index[3] = v1 * kWidth + u1;
    weight[0] = (1 - au) * (1 - av);
    weight[1] = au * (1 - av);
    weight[2] = (1 - au) * av;
    weight[3] = au * av;
  }
  // Colour (after the sigmoid) and, for backward, d colour / d logit per channel.
  void colour(const int32_t* index, const float* weight, float* rgb, float* slope) const {
    for (int a = 0; a < 3; ++a) {
      float x = 0;
      for (int k = 0; k < 4; ++k) x += weight[k] * logits[3 * index[k] + a];
      rgb[a] = sigmoid(x);
      if (slope) slope[a] = rgb[a] * (1 - rgb[a]);
    }
  }
};

}  // namespace ngpmpc::recon::cpu
