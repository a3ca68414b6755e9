#pragma once
// Small pieces the CPU trainer's components share: block size, a counter-based random
// generator, the density activation, rotations, a parallel loop and ray-cube intervals.

#include <tbb/parallel_for.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

namespace ngpmpc::recon::cpu {

constexpr int kBlock = 256;      // samples per MLP block: Eigen's GEMM buffers stay on the stack
constexpr int kMarchChunk = 64;  // rays marched into one arena (ray_batch.h)
constexpr float kMaxLogDensity = 15.f;

inline uint64_t mix(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

// A small counter-based generator: the stream of a ray depends only on (seed, step, ray).
struct Rng {
  uint64_t state;
  explicit Rng(uint64_t seed) : state(mix(seed)) {}
  uint64_t next() { return state = mix(state); }
  float uniform() { return float(next() >> 40) * (1.0f / 16777216.0f); }
};

inline float truncExp(float x) { return std::exp(std::min(x, kMaxLogDensity)); }
inline float sigmoid(float x) { return 1.f / (1.f + std::exp(-x)); }

inline Eigen::Matrix3d expSo3(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-12) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

template <typename F>
void parallelFor(int64_t n, F&& f, int64_t grain = 1) {
  tbb::parallel_for(tbb::blocked_range<int64_t>(0, n, grain),
                    [&](const tbb::blocked_range<int64_t>& r) {
                      for (int64_t i = r.begin(); i < r.end(); ++i) f(i);
                    });
}

// Where the ray o + t d is inside the cube of half side `half` around `centre`: [t_in, t_out],
// empty (t_in > t_out) when it misses. t_in may be negative when o is inside.
inline void cubeInterval(const float* o, const float* d, const Eigen::Vector3f& centre, float half,
                         float* t_in, float* t_out) {
  *t_in = -std::numeric_limits<float>::infinity();
  *t_out = std::numeric_limits<float>::infinity();
  for (int a = 0; a < 3; ++a) {
    const float lo = centre[a] - half - o[a], hi = centre[a] + half - o[a];
    if (std::abs(d[a]) < 1e-9f) {
      if (lo > 0 || hi < 0) *t_in = std::numeric_limits<float>::infinity();
      continue;
    }
    const float t0 = lo / d[a], t1 = hi / d[a];
    *t_in = std::max(*t_in, std::min(t0, t1));
    *t_out = std::min(*t_out, std::max(t0, t1));
  }
}

}  // namespace ngpmpc::recon::cpu
