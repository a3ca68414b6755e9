// Depth maps of a density grid from the training cameras (SurfaceSource::kDepth and floater
// carving): a march through the trilinearly interpolated density with empty-space skipping,
// 16 rays to a vector (marchRays).
#include <limits>
#include <stdexcept>
#include <string>

#include "extraction/stages.h"

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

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

// What the march of one view's rays reads.
struct MarchGrid {
  const float* density;    // the grid's values (z fastest)
  const float* block_max;  // the largest density each kBlock^3 block interpolates to
  Eigen::Vector3i n, nb;   // samples and blocks per axis
  float voxel, step, target, skip_below;
};

// One ray, in index coordinates: its direction and where it enters and leaves the grid.
struct RayStart {
  int64_t pixel;
  Eigen::Vector3f d;
  float t, t_end;
};

// 16 rays at a time, one per lane (GCC vector types: AVX-512 registers here, narrower elsewhere).
// The helpers below pass them by value; they are internal to this file and inlined, so the note
// of a build without AVX-512 that such arguments' ABI differs between builds does not apply.
#pragma GCC diagnostic ignored "-Wpsabi"
constexpr int kLanes = 16;
using VF = float __attribute__((vector_size(4 * kLanes)));
using VI = int32_t __attribute__((vector_size(4 * kLanes)));

// Bit q set where lane q of `mask` is set.
inline uint32_t laneBits(const VI& mask) {
#if defined(__AVX512F__)
  return _mm512_cmpneq_epi32_mask(reinterpret_cast<const __m512i&>(mask), _mm512_setzero_si512());
#else
  uint32_t bits = 0;
  for (int q = 0; q < kLanes; ++q) bits |= uint32_t(mask[q] != 0) << q;
  return bits;
#endif
}

inline VF gather(const float* base, const VI& index, const VI& mask) {
#if defined(__AVX512F__)
  const __mmask16 k = __mmask16(laneBits(mask));
  const __m512 r = _mm512_mask_i32gather_ps(_mm512_setzero_ps(), k,
                                            reinterpret_cast<const __m512i&>(index), base, 4);
  return reinterpret_cast<const VF&>(r);
#else
  VF r = {};
  for (int q = 0; q < kLanes; ++q)
    if (mask[q]) r[q] = base[index[q]];
  return r;
#endif
}

// base[index] and base[index + 1] of each lane where `mask` is set (0 elsewhere): each pair as
// one 8-byte element, half as many elements to gather as two gathers of single floats.
inline void gatherPair(const float* base, const VI& index, const VI& mask, VF* first, VF* second) {
#if defined(__AVX512F__)
  const __mmask16 k = __mmask16(laneBits(mask));
  const __m512i idx = reinterpret_cast<const __m512i&>(index);
  const __m512 lo = _mm512_castpd_ps(_mm512_mask_i32gather_pd(
      _mm512_setzero_pd(), __mmask8(k), _mm512_castsi512_si256(idx), base, 4));
  const __m512 hi = _mm512_castpd_ps(_mm512_mask_i32gather_pd(
      _mm512_setzero_pd(), __mmask8(k >> 8), _mm512_extracti64x4_epi64(idx, 1), base, 4));
  const __m512i even = _mm512_set_epi32(30, 28, 26, 24, 22, 20, 18, 16, 14, 12, 10, 8, 6, 4, 2, 0);
  const __m512i odd = _mm512_add_epi32(even, _mm512_set1_epi32(1));
  const __m512 a = _mm512_permutex2var_ps(lo, even, hi), b = _mm512_permutex2var_ps(lo, odd, hi);
  *first = reinterpret_cast<const VF&>(a);
  *second = reinterpret_cast<const VF&>(b);
#else
  *first = VF{};
  *second = VF{};
  for (int q = 0; q < kLanes; ++q)
    if (mask[q]) {
      (*first)[q] = base[index[q]];
      (*second)[q] = base[index[q] + 1];
    }
#endif
}

inline VF vmin(const VF& a, const VF& b) { return a < b ? a : b; }
inline VF vmax(const VF& a, const VF& b) { return a > b ? a : b; }
inline VI vmin(const VI& a, const VI& b) { return a < b ? a : b; }
inline VI vmax(const VI& a, const VI& b) { return a > b ? a : b; }

// The rays of kLanes lanes in flight.
struct Lanes {
  VF d[3] = {}, inv_d[3] = {}, t = {}, t_end = {}, tau = {};
  VI active = {};
  int64_t pixel[kLanes] = {};
};

// One step of every active lane of `r`: over a block whose largest density is below
// grid.skip_below at once, adding that bound to the optical depth (never less than the truth),
// else half a voxel through the trilinearly interpolated density. A ray that reaches the
// target optical depth writes its distance (m) to out[pixel]; one that leaves the grid ends.
inline void stepLanes(const MarchGrid& grid, const Eigen::Vector3f& o, Lanes& r, float* out) {
  const float inf = std::numeric_limits<float>::infinity();
  const VF hi[3] = {VF{} + float(grid.n.x() - 1), VF{} + float(grid.n.y() - 1),
                    VF{} + float(grid.n.z() - 1)};
  const VI nb_last[3] = {VI{} + (grid.nb.x() - 1), VI{} + (grid.nb.y() - 1),
                         VI{} + (grid.nb.z() - 1)};
  const VI cell_last[3] = {VI{} + (grid.n.x() - 2), VI{} + (grid.n.y() - 2),
                           VI{} + (grid.n.z() - 2)};
  const int32_t sy = grid.n.z(), sx = grid.n.y() * grid.n.z();
  const int32_t corner[8] = {0, 1, sy, sy + 1, sx, sx + 1, sx + sy, sx + sy + 1};
  const float block = float(kBlock), voxel = grid.voxel;
  const VF t = r.t, t_end = r.t_end, tau = r.tau;

  VI bc[3];
  for (int a = 0; a < 3; ++a) {
    const VF p = o[a] + t * r.d[a];
    bc[a] = vmin(vmax(__builtin_convertvector(p / block, VI), VI{}), nb_last[a]);
  }
  const VI bindex = (bc[0] * grid.nb.y() + bc[1]) * grid.nb.z() + bc[2];
  const VF bmax = gather(grid.block_max, bindex, r.active);
  const VI skip = r.active & (bmax < grid.skip_below);
  const VI fine = r.active & ~skip;

  // Skipping: to where the ray leaves the block (the slab test against it).
  VF b1 = VF{} + inf;
  for (int a = 0; a < 3; ++a) {
    const VF blo = __builtin_convertvector(bc[a] * kBlock, VF);
    const VF ta = (blo - o[a]) * r.inv_d[a], tb = (blo + block - o[a]) * r.inv_d[a];
    const VI valid = (ta == ta) & (tb == tb);  // not NaN (parallel and on the boundary)
    b1 = valid ? vmin(b1, ta > tb ? ta : tb) : b1;
  }
  const VF len = vmax(vmin(b1, t_end) - t, VF{} + 1e-3f);

  // A half-voxel step: the density at its middle.
  VI i[3];
  VF f[3];
  const VF tm = vmin(t + 0.5f * grid.step, t_end);
  for (int a = 0; a < 3; ++a) {
    const VF q = vmin(vmax(o[a] + tm * r.d[a], VF{}), hi[a]);
    i[a] = vmin(__builtin_convertvector(q, VI), cell_last[a]);
    f[a] = q - __builtin_convertvector(i[a], VF);
  }
  const VI cell = i[0] * sx + i[1] * sy + i[2];
  VF c[8];
  for (int k = 0; k < 8; k += 2) gatherPair(grid.density, cell + corner[k], fine, &c[k], &c[k + 1]);
  const VF c00 = c[0] + f[2] * (c[1] - c[0]), c01 = c[2] + f[2] * (c[3] - c[2]);
  const VF c10 = c[4] + f[2] * (c[5] - c[4]), c11 = c[6] + f[2] * (c[7] - c[6]);
  const VF c0 = c00 + f[1] * (c01 - c00), c1 = c10 + f[1] * (c11 - c10);
  const VF sigma = vmax(c0 + f[0] * (c1 - c0), VF{});
  const VF h = vmin(VF{} + grid.step, t_end - t);

  const VF density = skip ? bmax : sigma;
  const VF advance = skip ? len : h;
  const VF add = density * advance * voxel;
  const VI reached = r.active & (tau + add >= grid.target);
  const VF hit = t + (grid.target - tau) / (density * voxel);
  for (uint32_t bits = laneBits(reached); bits; bits &= bits - 1) {
    const int q = __builtin_ctz(bits);
    out[r.pixel[q]] = hit[q] * voxel;
  }
  VI active = r.active & ~reached;
  r.tau = active ? tau + add : tau;
  r.t = active ? t + advance : t;
  r.active = active & (r.t < t_end);
}

// Marches the rays that nextRay(RayStart*) hands out (false: none left) from o, to where their
// optical depth reaches grid.target, and writes that distance (m; out stays as it is where a
// ray leaves the grid first) to out[pixel]. kGroups groups of lanes step in turn, so that one
// group's gathers wait while another computes; a lane takes the next ray as soon as its own ends.
template <typename NextRay>
void marchRays(const MarchGrid& grid, const Eigen::Vector3f& o, NextRay&& nextRay, float* out) {
  constexpr int kGroups = 2;
  Lanes lanes[kGroups];
  bool more = true;
  for (;;) {
    bool any = false;
    for (Lanes& r : lanes) {
      uint32_t idle = more ? ~laneBits(r.active) & ((1u << kLanes) - 1) : 0;
      for (; idle && more; idle &= idle - 1) {
        const int q = __builtin_ctz(idle);
        RayStart s;
        if (!(more = nextRay(&s))) break;
        for (int a = 0; a < 3; ++a) {
          r.d[a][q] = s.d[a];
          r.inv_d[a][q] = 1.f / s.d[a];
        }
        r.t[q] = s.t;
        r.t_end[q] = s.t_end;
        r.tau[q] = 0;
        r.pixel[q] = s.pixel;
        r.active[q] = -1;
      }
      any = any || laneBits(r.active) != 0;
    }
    if (!any) return;
    for (Lanes& r : lanes) stepLanes(grid, o, r, out);
  }
}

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
  if (double(n.prod()) >= 2147483648.0)
    throw std::invalid_argument("density grid: at most 2^31 voxels for depth maps, got " +
                                std::to_string(double(n.prod())));
  const Eigen::Vector3f lo = Eigen::Vector3f::Zero(), hi = (n.array() - 1).cast<float>();
  const MarchGrid grid{v, block_max.data(), n, nb, voxel, step, target, skip_below};
  Progress progress("depth maps", int64_t(poses.size()), "views");
  tbb::parallel_for(size_t(0), poses.size(), [&](size_t view) {
    std::vector<float>& out = maps.range_m[view];
    out.assign(size_t(maps.width) * maps.height, std::numeric_limits<float>::infinity());
    const Eigen::Matrix3f R = poses[view].linear().cast<float>();
    // The ray in index coordinates: origin and direction scaled by 1 / voxel, so that the ray
    // parameter stays a distance in index units (voxels).
    const Eigen::Vector3f o =
        ((poses[view].translation() - g.origin_m) / double(voxel)).cast<float>();
    const int64_t pixels = int64_t(maps.width) * maps.height;
    int64_t next = 0;
    // The next pixel whose ray crosses the grid, with its direction and extent there.
    auto nextRay = [&](RayStart* r) {
      for (; next < pixels; ++next) {
        const int a = int(next % maps.width), b = int(next / maps.width);
        r->d =
            (R * Eigen::Vector3f(float((a - maps.cx) / maps.fx), float((b - maps.cy) / maps.fy), 1))
                .normalized();
        if (!slab(o, r->d.cwiseInverse(), lo, hi, &r->t, &r->t_end)) continue;
        r->pixel = next++;
        return true;
      }
      return false;
    };
    marchRays(grid, o, nextRay, out.data());
    progress.advance();
  });
  progress.finish();
  return maps;
}

}  // namespace ngpmpc::recon
