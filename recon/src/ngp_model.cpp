#include "ngpmpc/recon/ngp_model.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>
#include <stdexcept>

#include "mlp_gemm.h"

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace ngpmpc::recon {

std::string HashEncodingConfig::validate() const {
  std::string e = validateParameters(hashEncodingParameters(), *this);
  if (e.empty() && finest_resolution < base_resolution)
    e = "finest_resolution must be in [base_resolution, 1e6], got " +
        std::to_string(finest_resolution);
  return e;
}

HashEncoding::HashEncoding(const HashEncodingConfig& c, uint64_t seed)
    : levels_(c.levels), features_(c.features_per_level) {
  if (const std::string e = c.validate(); !e.empty())
    throw std::invalid_argument("hash encoding: " + e);
  const int64_t table = int64_t(1) << c.log2_table_size;
  const double b =
      levels_ > 1
          ? std::exp((std::log(c.finest_resolution) - std::log(c.base_resolution)) / (levels_ - 1))
          : 1.0;
  int64_t total = 0;
  for (int l = 0; l < levels_; ++l) {
    const double res = std::floor(c.base_resolution * std::pow(b, l));
    const double side = res + 2;
    const bool dense = side * side * side <= double(table);
    resolution_.push_back(res);
    dense_.push_back(dense);
    offset_.push_back(total);
    size_.push_back(dense ? int64_t(side * side * side) : table);
    total += size_.back();
  }
  params_.resize(size_t(total) * features_);
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> init(-1e-4f, 1e-4f);
  for (float& p : params_) p = init(rng);
}

// Samples are processed in groups: first every corner index and weight of a group (pure
// arithmetic), with a prefetch of each corner's table row, then the gathers. The corners of the
// next group are computed before the current group is gathered, so that its rows have a whole
// group's work to arrive in, and the memory system fetches many rows at once instead of one
// sample's eight at a time. The kernels are instantiated for 1, 2, 4 and 8 features per level,
// so that the feature loops unroll into vector operations; kF = 0 takes the count at run time.
namespace {
constexpr int kGroup = 16;
// Corner-major, so that one corner of the whole group is one vector.
struct CornerGroup {
  uint32_t index[8][kGroup];
  float weight[8][kGroup];
  float dw[8][3][kGroup];
};

// One level's geometry as the corner computation needs it.
struct LevelGrid {
  float res;
  uint32_t side;  // res + 2: the dense index range per axis
  bool dense;
  uint64_t size;  // entries (a power of two when hashed)
};

// A group's 16 lanes (GCC vector types: AVX-512 registers here, narrower ones elsewhere).
using GroupF = float __attribute__((vector_size(4 * kGroup)));
using GroupI = int32_t __attribute__((vector_size(4 * kGroup)));
using GroupU = uint32_t __attribute__((vector_size(4 * kGroup)));
template <typename V, typename T>
inline void storeLanes(T* out, const V& v) {
  std::memcpy(out, &v, sizeof v);
}

// Writes the entry index within the level and the trilinear weight of the 8 corners around each
// of the m (<= kGroup) points at xyz, and with kGrad also d weight / d position, all lanes at
// once. Indices are 32-bit: a level holds at most 2^26 entries, and the hash's low bits are
// those of the 64-bit products. Lanes past m hold the corners of the origin.
template <bool kGrad>
inline void corners(const LevelGrid& lv, const float* xyz, int m, CornerGroup& g) {
  const float res = lv.res;
  GroupF points[3];
  if (m == kGroup) {
    // x, y and z of the 16 points from three vector loads of their 48 floats. Filling the lanes
    // one float at a time and reading them back as a vector stalls every group (the loads
    // cannot take their data from the pending scalar stores).
    GroupF v[3];
    std::memcpy(v, xyz, sizeof v);
    const GroupI first[3] = {{0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 0, 0, 0, 0, 0},
                             {1, 4, 7, 10, 13, 16, 19, 22, 25, 28, 31, 0, 0, 0, 0, 0},
                             {2, 5, 8, 11, 14, 17, 20, 23, 26, 29, 0, 0, 0, 0, 0, 0}};
    const GroupI second[3] = {{0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 17, 20, 23, 26, 29},
                              {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 18, 21, 24, 27, 30},
                              {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 16, 19, 22, 25, 28, 31}};
    for (int a = 0; a < 3; ++a)
      points[a] = __builtin_shuffle(__builtin_shuffle(v[0], v[1], first[a]), v[2], second[a]);
  } else {
    float lanes[3][kGroup];
    for (int q = 0; q < kGroup; ++q)
      for (int a = 0; a < 3; ++a) lanes[a][q] = q < m ? xyz[3 * q + a] : 0.f;
    std::memcpy(points, lanes, sizeof points);
  }
  GroupF f[3];
  GroupI base[3];
  for (int a = 0; a < 3; ++a) {
    const GroupF p = points[a];
    // Clamped so that the conversion to int32 is defined; floor is the truncation, less one
    // where that rounded up (negative positions).
    GroupF pos = p * res + 0.5f;
    pos = pos < -1e9f ? -1e9f : pos;
    pos = pos > 1e9f ? 1e9f : pos;
    GroupI t = __builtin_convertvector(pos, GroupI);
    GroupF fl = __builtin_convertvector(t, GroupF);
    const GroupI up = fl > pos;  // -1 where the truncation rounded up
    fl = up ? fl - 1.f : fl;
    f[a] = pos - fl;
    base[a] = t + up;
  }
  const int32_t side = int32_t(lv.side);
  const GroupI in_range = (base[0] >= 0) & (base[1] >= 0) & (base[2] >= 0) & (base[0] + 1 < side) &
                          (base[1] + 1 < side) & (base[2] + 1 < side);
  if (lv.dense) {
    const uint32_t s = lv.side;
    const GroupU b = ((GroupU)base[0] * s + (GroupU)base[1]) * s + (GroupU)base[2];
    for (int c = 0; c < 8; ++c)
      storeLanes(g.index[c], b + ((c & 1) * s * s + ((c >> 1) & 1) * s + uint32_t(c >> 2)));
    // A dense level's corners outside its grid (points outside the unit cube) wrap by the
    // hash modulo the level's size.
    for (int q = 0; q < kGroup; ++q) {
      if (in_range[q]) continue;
      for (int c = 0; c < 8; ++c) {
        const int64_t i = int64_t(base[0][q]) + (c & 1), j = int64_t(base[1][q]) + ((c >> 1) & 1),
                      k = int64_t(base[2][q]) + (c >> 2);
        const uint64_t h =
            uint64_t(i) ^ (uint64_t(j) * 2654435761ull) ^ (uint64_t(k) * 805459861ull);
        g.index[c][q] = uint32_t(h % lv.size);
      }
    }
  } else {
    const uint32_t mask = uint32_t(lv.size - 1);
    const GroupU hi[2] = {(GroupU)base[0], (GroupU)(base[0] + 1)};
    const GroupU hj[2] = {(GroupU)base[1] * 2654435761u, (GroupU)(base[1] + 1) * 2654435761u};
    const GroupU hk[2] = {(GroupU)base[2] * 805459861u, (GroupU)(base[2] + 1) * 805459861u};
    for (int c = 0; c < 8; ++c)
      storeLanes(g.index[c], (hi[c & 1] ^ hj[(c >> 1) & 1] ^ hk[c >> 2]) & mask);
  }
  for (int c = 0; c < 8; ++c) {
    const GroupF wx = (c & 1) ? f[0] : 1 - f[0];
    const GroupF wy = ((c >> 1) & 1) ? f[1] : 1 - f[1];
    const GroupF wz = (c >> 2) ? f[2] : 1 - f[2];
    storeLanes(g.weight[c], wx * wy * wz);
    if constexpr (kGrad) {
      storeLanes(g.dw[c][0], ((c & 1) ? 1.f : -1.f) * wy * wz * res);
      storeLanes(g.dw[c][1], (((c >> 1) & 1) ? 1.f : -1.f) * wx * wz * res);
      storeLanes(g.dw[c][2], ((c >> 2) ? 1.f : -1.f) * wx * wy * res);
    }
  }
}

// Runs prepare(first sample, samples, group) for each group of n samples one group ahead of
// gather(first sample, samples, group).
template <typename Prepare, typename Gather>
void pipelinedGroups(int64_t n, Prepare&& prepare, Gather&& gather) {
  auto size = [n](int64_t s0) { return int(std::min<int64_t>(kGroup, n - s0)); };
  CornerGroup groups[2];
  if (n > 0) prepare(0, size(0), groups[0]);
  for (int64_t s0 = 0, b = 0; s0 < n; s0 += kGroup, b ^= 1) {
    if (s0 + kGroup < n) prepare(s0 + kGroup, size(s0 + kGroup), groups[b ^ 1]);
    gather(s0, size(s0), groups[b]);
  }
}

template <int kF>
void encodeLevel(const LevelGrid& lv, const float* table, int features, int dims, int level,
                 const float* xyz, int64_t n, float* out) {
  const int F = kF > 0 ? kF : features;
  auto prepare = [&](int64_t s0, int m, CornerGroup& g) {
    corners<false>(lv, xyz + 3 * s0, m, g);
    for (int q = 0; q < m; ++q)
      for (int c = 0; c < 8; ++c) __builtin_prefetch(table + size_t(g.index[c][q]) * F);
  };
#if defined(__AVX512F__)
  if constexpr (kF == 2) {
    // Two features per entry are one 8-byte row: each corner of the whole group is two gathers
    // of 8 rows, weighted in place (each weight duplicated over its row's two features), and
    // each sample's two features are one 8-byte store. The same products and sums, in the same
    // order, as the scalar loop below.
    const __m512i dup_lo = _mm512_set_epi32(7, 7, 6, 6, 5, 5, 4, 4, 3, 3, 2, 2, 1, 1, 0, 0);
    const __m512i dup_hi = _mm512_add_epi32(dup_lo, _mm512_set1_epi32(8));
    const __m512i dst =
        _mm512_mullo_epi32(_mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0),
                           _mm512_set1_epi32(dims / 2));
    const bool even_dims = dims % 2 == 0;
    pipelinedGroups(n, prepare, [&](int64_t s0, int m, const CornerGroup& g) {
      __m512 acc_lo = _mm512_setzero_ps(), acc_hi = _mm512_setzero_ps();
      for (int c = 0; c < 8; ++c) {
        const __m512i idx = _mm512_loadu_si512(g.index[c]);
        const __m512 rows_lo =
            _mm512_castpd_ps(_mm512_i32gather_pd(_mm512_castsi512_si256(idx), table, 8));
        const __m512 rows_hi =
            _mm512_castpd_ps(_mm512_i32gather_pd(_mm512_extracti64x4_epi64(idx, 1), table, 8));
        const __m512 w = _mm512_loadu_ps(g.weight[c]);
        acc_lo = _mm512_fmadd_ps(_mm512_permutexvar_ps(dup_lo, w), rows_lo, acc_lo);
        acc_hi = _mm512_fmadd_ps(_mm512_permutexvar_ps(dup_hi, w), rows_hi, acc_hi);
      }
      float* o = out + s0 * dims + level * 2;
      if (even_dims && m == kGroup && (reinterpret_cast<uintptr_t>(o) % 8) == 0) {
        _mm512_i32scatter_pd(o, _mm512_castsi512_si256(dst), _mm512_castps_pd(acc_lo), 8);
        _mm512_i32scatter_pd(o + 8 * dims, _mm512_castsi512_si256(dst), _mm512_castps_pd(acc_hi),
                             8);
        return;
      }
      float lanes[2 * kGroup];
      _mm512_storeu_ps(lanes, acc_lo);
      _mm512_storeu_ps(lanes + kGroup, acc_hi);
      for (int q = 0; q < m; ++q) {
        o[q * dims] = lanes[2 * q];
        o[q * dims + 1] = lanes[2 * q + 1];
      }
    });
    return;
  }
#endif
  pipelinedGroups(n, prepare, [&](int64_t s0, int m, const CornerGroup& g) {
    for (int q = 0; q < m; ++q) {
      float acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
      for (int c = 0; c < 8; ++c) {
        const float* e = table + size_t(g.index[c][q]) * F;
        const float w = g.weight[c][q];
        for (int f = 0; f < F; ++f) acc[f] += w * e[f];
      }
      float* o = out + (s0 + q) * dims + level * F;
      for (int f = 0; f < F; ++f) o[f] = acc[f];
    }
  });
}

template <int kF>
void encodeLevelBackward(const LevelGrid& lv, const float* table, float* grad_level, int features,
                         const float* xyz, int64_t n, const float* d_out, int64_t stride,
                         uint64_t* touched_bits, float* d_xyz, const uint8_t* xyz_wanted) {
  const int F = kF > 0 ? kF : features;
  auto prepare = [&](int64_t s0, int m, CornerGroup& g) {
    if (d_xyz)
      corners<true>(lv, xyz + 3 * s0, m, g);
    else
      corners<false>(lv, xyz + 3 * s0, m, g);
    for (int q = 0; q < m; ++q) {
      const bool table_read = d_xyz && (!xyz_wanted || xyz_wanted[s0 + q]);
      for (int c = 0; c < 8; ++c) {
        const size_t row = size_t(g.index[c][q]) * F;
        __builtin_prefetch(grad_level + row, 1);
        if (table_read) __builtin_prefetch(table + row);
      }
    }
  };
  pipelinedGroups(n, prepare, [&](int64_t s0, int m, const CornerGroup& g) {
    for (int q = 0; q < m; ++q) {
      const int64_t s = s0 + q;
      const bool position = d_xyz && (!xyz_wanted || xyz_wanted[s]);
      const float* go = d_out + s * stride;
      float gof[8];
      for (int f = 0; f < F; ++f) gof[f] = go[f];
      float dp[3] = {0, 0, 0};
      for (int c = 0; c < 8; ++c) {
        const uint32_t index = g.index[c][q];
        float* ge = grad_level + size_t(index) * F;
        touched_bits[index >> 6] |= uint64_t(1) << (index & 63);
        const float w = g.weight[c][q];
        for (int f = 0; f < F; ++f) ge[f] += w * gof[f];
        if (position) {
          const float* e = table + size_t(index) * F;
          float dot = 0;
          for (int f = 0; f < F; ++f) dot += gof[f] * e[f];
          for (int a = 0; a < 3; ++a) dp[a] += dot * g.dw[c][a][q];
        }
      }
      if (d_xyz)
        for (int a = 0; a < 3; ++a) d_xyz[3 * s + a] = dp[a];
    }
  });
}

// Calls kernel.template operator()<kF>() with kF the compile-time feature count when it is one
// of the instantiated ones, else kF = 0.
template <typename Kernel>
void byFeatures(int features, Kernel&& kernel) {
  switch (features) {
    case 1:
      kernel.template operator()<1>();
      break;
    case 2:
      kernel.template operator()<2>();
      break;
    case 4:
      kernel.template operator()<4>();
      break;
    case 8:
      kernel.template operator()<8>();
      break;
    default:
      kernel.template operator()<0>();
      break;
  }
}
}  // namespace

void HashEncoding::forwardLevel(int level, const float* xyz, int64_t n, float* out) const {
  const LevelGrid lv{float(resolution_[level]), uint32_t(resolution_[level]) + 2,
                     bool(dense_[level]), uint64_t(size_[level])};
  const float* table = params_.data() + offset_[level] * features_;
  byFeatures(features_, [&]<int kF>() {
    encodeLevel<kF>(lv, table, features_, outputDims(), level, xyz, n, out);
  });
}

void HashEncoding::backwardLevel(int level, const float* xyz, int64_t n, const float* d_out,
                                 int64_t stride, float* grad, uint64_t* touched_bits, float* d_xyz,
                                 const uint8_t* xyz_wanted) const {
  const LevelGrid lv{float(resolution_[level]), uint32_t(resolution_[level]) + 2,
                     bool(dense_[level]), uint64_t(size_[level])};
  const int64_t off = offset_[level] * features_;
  byFeatures(features_, [&]<int kF>() {
    encodeLevelBackward<kF>(lv, params_.data() + off, grad + off, features_, xyz, n, d_out, stride,
                            touched_bits, d_xyz, xyz_wanted);
  });
}

void HashEncoding::forward(const float* xyz, int64_t n, float* out) const {
  for (int l = 0; l < levels_; ++l) forwardLevel(l, xyz, n, out);
}

// ---------------------------------------------------------------------------------------------

bool mlpBf16Instructions() { return gemm::bf16Instructions(); }

Mlp::Mlp(int inputs, int hidden, int hidden_layers, int outputs, uint64_t seed)
    : inputs_(inputs), hidden_(hidden), outputs_(outputs) {
  if (inputs < 1 || hidden < 1 || hidden_layers < 1 || outputs < 1)
    throw std::invalid_argument("mlp: every layer needs at least one neuron");
  std::mt19937_64 rng(seed);
  int fan_in = inputs;
  for (int l = 0; l <= hidden_layers; ++l) {
    const int fan_out = l == hidden_layers ? outputs : hidden;
    // He-uniform for the ReLU layers; the same bound keeps the linear output layer small.
    const float bound = std::sqrt(6.0f / float(fan_in));
    std::uniform_real_distribution<float> u(-bound, bound);
    MatrixXf w(fan_out, fan_in);
    for (int64_t i = 0; i < w.size(); ++i) w.data()[i] = u(rng);
    weights_.push_back(std::move(w));
    fan_in = fan_out;
  }
}

int64_t Mlp::parameterCount() const {
  int64_t n = 0;
  for (const MatrixXf& w : weights_) n += w.size();
  return n;
}

Mlp::Workspace Mlp::makeWorkspace(int capacity, bool for_backward) const {
  Workspace ws;
  for (int l = 0; l < hiddenLayers(); ++l)
    ws.hidden.emplace_back(MatrixXf::Zero(hidden_, capacity));
  if (!for_backward) return ws;
  for (int l = 0; l < hiddenLayers(); ++l)
    ws.d_hidden.emplace_back(MatrixXf::Zero(hidden_, capacity));
  for (const MatrixXf& w : weights_) {
    ws.d_weights.emplace_back(MatrixXf::Zero(w.rows(), w.cols()));
    ws.transposed.emplace_back(MatrixXf::Zero(w.cols(), w.rows()));
  }
  return ws;
}

// Each product goes to the kernels of mlp_gemm.h when its output's rows fit them (hidden widths
// and outputs that are multiples of 16), else to Eigen.
namespace {
using ConstBlock = Eigen::Ref<const MatrixXf>;

// y (rows of a x n) = a x, with negative values clamped to 0 when relu.
template <typename Out>
void layer(const MatrixXf& a, const ConstBlock& x, Out&& y, int n, bool relu, gemm::Precision p) {
  if (gemm::supports(int(a.rows()))) {
    gemm::product(a.data(), int(a.rows()), int(a.cols()), x.data(), x.outerStride(), y.data(),
                  y.outerStride(), n, relu, nullptr, 0, p);
    return;
  }
  auto out = y.leftCols(n);
  out.noalias() = a * x.leftCols(n);
  if (relu) out = out.cwiseMax(0.f);
}

// d_weights = dy x^T over n samples.
void weightGradient(const ConstBlock& dy, const ConstBlock& x, int n, MatrixXf& d_weights,
                    gemm::Precision p) {
  if (gemm::supports(int(dy.rows()))) {
    gemm::outerSum(dy.data(), int(dy.rows()), dy.outerStride(), x.data(), int(x.rows()),
                   x.outerStride(), n, d_weights.data(), p);
    return;
  }
  d_weights.noalias() = dy.leftCols(n) * x.leftCols(n).transpose();
}

// dx = w^T dy, zeroed where `active` (the layer's ReLU output, null for none) is not positive;
// w_t holds w's transpose for the kernels.
template <typename Out>
void inputGradient(const MatrixXf& w, MatrixXf& w_t, const ConstBlock& dy, Out&& dx, int n,
                   const MatrixXf* active, gemm::Precision p) {
  if (gemm::supports(int(w.cols()))) {
    w_t = w.transpose();
    gemm::product(w_t.data(), int(w_t.rows()), int(w_t.cols()), dy.data(), dy.outerStride(),
                  dx.data(), dx.outerStride(), n, false, active ? active->data() : nullptr,
                  active ? active->outerStride() : 0, p);
    return;
  }
  auto out = dx.leftCols(n);
  out.noalias() = w.transpose() * dy.leftCols(n);
  if (active) out = (active->leftCols(n).array() > 0.f).select(out, 0.f);
}
}  // namespace

void Mlp::forward(const Eigen::Ref<const MatrixXf>& in, Eigen::Ref<MatrixXf> out, int n,
                  Workspace& ws) const {
  const int layers = hiddenLayers();
  const gemm::Precision p = bf16_ ? gemm::Precision::kBfloat16 : gemm::Precision::kFloat32;
  for (int l = 0; l < layers; ++l)
    layer(weights_[l], l == 0 ? ConstBlock(in) : ConstBlock(ws.hidden[l - 1]), ws.hidden[l], n,
          true, p);
  layer(weights_[layers], ws.hidden[layers - 1], out, n, false, p);
}

void Mlp::backward(const Eigen::Ref<const MatrixXf>& in, const Eigen::Ref<const MatrixXf>& d_out,
                   int n, Workspace& ws, Eigen::Ref<MatrixXf>* d_in) const {
  const int layers = hiddenLayers();
  if (ws.d_weights.size() != weights_.size())
    throw std::logic_error("Mlp::backward: the workspace was made for forward passes only");
  const gemm::Precision p = bf16_ ? gemm::Precision::kBfloat16 : gemm::Precision::kFloat32;
  weightGradient(d_out, ws.hidden[layers - 1], n, ws.d_weights[layers], p);
  for (int l = layers - 1; l >= 0; --l) {
    // ReLU: no gradient where the activation was clamped to zero.
    inputGradient(weights_[l + 1], ws.transposed[l + 1],
                  l == layers - 1 ? ConstBlock(d_out) : ConstBlock(ws.d_hidden[l + 1]),
                  ws.d_hidden[l], n, &ws.hidden[l], p);
    weightGradient(ws.d_hidden[l], l == 0 ? ConstBlock(in) : ConstBlock(ws.hidden[l - 1]), n,
                   ws.d_weights[l], p);
  }
  if (d_in) inputGradient(weights_[0], ws.transposed[0], ws.d_hidden[0], *d_in, n, nullptr, p);
}

// ---------------------------------------------------------------------------------------------

float compositeRay(const float* sigma, const float* dt, const float* rgb, int64_t n,
                   const float* bg, float* color) {
  float T = 1.f, c[3] = {0, 0, 0};
  for (int64_t i = 0; i < n; ++i) {
    const float w = T * (1.f - std::exp(-sigma[i] * dt[i]));
    for (int a = 0; a < 3; ++a) c[a] += w * rgb[3 * i + a];
    T -= w;
  }
  for (int a = 0; a < 3; ++a) color[a] = c[a] + T * bg[a];
  return T;
}

void compositeRayBackward(const float* sigma, const float* dt, const float* rgb, int64_t n,
                          const float* color, const float* g, float* d_sigma, float* d_rgb) {
  float T = 1.f, acc[3] = {0, 0, 0};
  for (int64_t i = 0; i < n; ++i) {
    const float w = T * (1.f - std::exp(-sigma[i] * dt[i]));
    const float T_next = T - w;
    float cg = 0, sg = 0;
    for (int a = 0; a < 3; ++a) {
      const float c = rgb[3 * i + a];
      d_rgb[3 * i + a] = w * g[a];
      acc[a] += w * c;
      cg += c * g[a];
      sg += (color[a] - acc[a]) * g[a];
    }
    d_sigma[i] = dt[i] * (T_next * cg - sg);
    T = T_next;
  }
}

float distortionLoss(const float* sigma, const float* dt, const float* t, int64_t n, float scale,
                     float* d_sigma) {
  // With W_<k and M_<k the sums of w_j and w_j m_j before sample k (W_>k, M_>k after it):
  //   sum_ij w_i w_j |m_i - m_j| = 2 sum_i w_i (m_i W_<i - M_<i),
  //   G_k = dL/dw_k = 2 (m_k W_<k - M_<k + M_>k - m_k W_>k) + 2/3 w_k dt_k,
  //   dL/dsigma_k = dt_k (T_{k+1} G_k - sum_{i>k} G_i w_i)   (through w_i = T_i alpha_i).
  // Three forward walks (totals; G and its weighted total; the gradient) keep it O(n) with no
  // scratch memory. Each walk recomputes the weights the same way, so they agree exactly.
  float T = 1.f, W = 0.f, M = 0.f, loss = 0.f;
  for (int64_t i = 0; i < n; ++i) {
    const float w = T * (1.f - std::exp(-sigma[i] * dt[i]));
    const float m = t[i] + 0.5f * dt[i];
    loss += 2.f * w * (m * W - M) + w * w * dt[i] / 3.f;
    W += w;
    M += w * m;
    T -= w;
  }
  if (!d_sigma) return loss;
  const float W_total = W, M_total = M;
  auto G = [&](float w, float m, float dt_k, float W_before, float M_before) {
    const float W_after = W_total - W_before - w, M_after = M_total - M_before - w * m;
    return 2.f * (m * W_before - M_before + M_after - m * W_after) + 2.f / 3.f * w * dt_k;
  };
  float GW_total = 0.f;
  T = 1.f, W = 0.f, M = 0.f;
  for (int64_t i = 0; i < n; ++i) {
    const float w = T * (1.f - std::exp(-sigma[i] * dt[i]));
    const float m = t[i] + 0.5f * dt[i];
    GW_total += G(w, m, dt[i], W, M) * w;
    W += w;
    M += w * m;
    T -= w;
  }
  float GW_upto = 0.f;
  T = 1.f, W = 0.f, M = 0.f;
  for (int64_t k = 0; k < n; ++k) {
    const float w = T * (1.f - std::exp(-sigma[k] * dt[k]));
    const float m = t[k] + 0.5f * dt[k];
    const float g = G(w, m, dt[k], W, M);
    GW_upto += g * w;
    const float T_next = T - w;
    d_sigma[k] += scale * dt[k] * (T_next * g - (GW_total - GW_upto));
    W += w;
    M += w * m;
    T = T_next;
  }
  return loss;
}

void sphericalHarmonics16(float x, float y, float z, float* o) {
  const float xx = x * x, yy = y * y, zz = z * z, xy = x * y, yz = y * z, xz = x * z;
  o[0] = 0.28209479177f;
  o[1] = -0.48860251190f * y;
  o[2] = 0.48860251190f * z;
  o[3] = -0.48860251190f * x;
  o[4] = 1.09254843059f * xy;
  o[5] = -1.09254843059f * yz;
  o[6] = 0.94617469575f * zz - 0.31539156525f;
  o[7] = -1.09254843059f * xz;
  o[8] = 0.54627421529f * (xx - yy);
  o[9] = 0.59004358992f * y * (-3.0f * xx + yy);
  o[10] = 2.89061144264f * xy * z;
  o[11] = 0.45704579946f * y * (1.0f - 5.0f * zz);
  o[12] = 0.37317633259f * z * (5.0f * zz - 3.0f);
  o[13] = 0.45704579946f * x * (1.0f - 5.0f * zz);
  o[14] = 1.44530572132f * z * (xx - yy);
  o[15] = 0.59004358992f * x * (-xx + 3.0f * yy);
}

// ---------------------------------------------------------------------------------------------

void DenseAdam::update(float* p, const float* g, int64_t n, const AdamConfig& c, double lr,
                       int64_t step, int64_t offset) {
  if (offset < 0 || offset + n > int64_t(m_.size()))
    throw std::out_of_range("DenseAdam: entries [" + std::to_string(offset) + ", " +
                            std::to_string(offset + n) + ") outside its " +
                            std::to_string(m_.size()));
  float* m = m_.data() + offset;
  float* v = v_.data() + offset;
  const float b1 = float(c.beta1), b2 = float(c.beta2);
  const float c1 = float(1 - std::pow(c.beta1, double(step)));
  const float c2 = float(1 - std::pow(c.beta2, double(step)));
  const float rate = float(lr), eps = float(c.epsilon), wd = float(c.weight_decay);
  for (int64_t i = 0; i < n; ++i) {
    const float gi = g[i] + wd * p[i];
    m[i] = b1 * m[i] + (1 - b1) * gi;
    v[i] = b2 * v[i] + (1 - b2) * gi * gi;
    p[i] -= rate * (m[i] / c1) / (std::sqrt(v[i] / c2) + eps);
  }
}

SparseAdam::SparseAdam(int64_t entries, int features, double beta1, double beta2)
    : features_(features),
      m_(size_t(entries) * features, 0.f),
      v_(size_t(entries) * features, 0.f),
      last_(size_t(entries), 0u),
      beta1_(beta1),
      beta2_(beta2),
      decay1_(kDecayTable),
      decay2_(kDecayTable) {
  // beta^k for the k steps since an entry's last update, looked up instead of pow(). Built
  // here, not on first use: levels are updated from several threads at once.
  for (int k = 0; k < kDecayTable; ++k) {
    decay1_[k] = float(std::pow(beta1, k));
    decay2_[k] = float(std::pow(beta2, k));
  }
}

namespace {
// The Adam update of n features with per-feature decays and step sizes (step 0: unchanged, as
// its gradient is 0 and its decays are 1). Restrict-qualified, so that it vectorises.
void adamRun(float* __restrict p, float* __restrict g, float* __restrict m, float* __restrict v,
             const float* __restrict d1, const float* __restrict d2,
             const float* __restrict step_size, int n, float b1, float b2, float inv_sqrt_c2,
             float eps) {
  for (int i = 0; i < n; ++i) {
    const float gi = g[i];
    g[i] = 0;  // the gradient buffer is all zeros between steps
    m[i] = d1[i] * m[i] + (1 - b1) * gi;
    v[i] = d2[i] * v[i] + (1 - b2) * gi * gi;
    p[i] -= step_size[i] * m[i] / (std::sqrt(v[i]) * inv_sqrt_c2 + eps);
  }
}
}  // namespace

int64_t SparseAdam::update(float* p, float* g, uint64_t* touched_bits, int64_t level_entries,
                           int64_t entry_offset, const AdamConfig& c, double lr, uint32_t step) {
  if (c.beta1 != beta1_ || c.beta2 != beta2_)
    throw std::invalid_argument("SparseAdam: betas differ from those it was built with");
  const float b1 = float(c.beta1), b2 = float(c.beta2);
  const float eps = float(c.epsilon);
  // rate (m / c1) / (sqrt(v / c2) + eps) with the bias corrections taken out of the loop: one
  // division and one square root per feature.
  const float step_size = float(lr / (1 - std::pow(c.beta1, double(step))));
  const float inv_sqrt_c2 = float(1 / std::sqrt(1 - std::pow(c.beta2, double(step))));
  // The entries in index order, one word of the bit set at a time: the moments, parameters and
  // gradients are read as forward streams, which the hardware prefetches. A word with many
  // entries touched is updated whole, as vectors: its untouched entries get decays of 1 and a
  // step of 0 (their gradients are 0), which leaves them exactly as they were.
  constexpr int kWholeWord = 16;  // touched entries from which a word is updated whole
  const int64_t words = (level_entries + 63) / 64;
  int64_t updated = 0;
  byFeatures(features_, [&]<int kF>() {
    const int F = kF > 0 ? kF : features_;
    float* m = m_.data();
    float* v = v_.data();
    float d1w[64 * 8], d2w[64 * 8], stepw[64 * 8];  // per feature of a whole word (F <= 8)
    for (int64_t w = 0; w < words; ++w) {
      uint64_t bits = touched_bits[w];
      if (!bits) continue;
      touched_bits[w] = 0;
      const int touched = __builtin_popcountll(bits);
      updated += touched;
      const int64_t e0 = entry_offset + w * 64;
      if (touched >= kWholeWord && (w + 1) * 64 <= level_entries) {
        std::fill_n(d1w, 64 * F, 1.f);
        std::fill_n(d2w, 64 * F, 1.f);
        std::fill_n(stepw, 64 * F, 0.f);
        while (bits) {
          const int i = __builtin_ctzll(bits);
          bits &= bits - 1;
          const uint32_t k = std::min<uint32_t>(step - last_[e0 + i], kDecayTable - 1);
          last_[e0 + i] = step;
          for (int f = 0; f < F; ++f) {
            d1w[i * F + f] = decay1_[k];
            d2w[i * F + f] = decay2_[k];
            stepw[i * F + f] = step_size;
          }
        }
        adamRun(p + e0 * F, g + e0 * F, m + e0 * F, v + e0 * F, d1w, d2w, stepw, 64 * F, b1, b2,
                inv_sqrt_c2, eps);
        continue;
      }
      while (bits) {
        const int64_t e = e0 + __builtin_ctzll(bits);
        bits &= bits - 1;
        const uint32_t k = std::min<uint32_t>(step - last_[e], kDecayTable - 1);
        last_[e] = step;
        const float d1 = decay1_[k], d2 = decay2_[k];
        // One entry's features as one short vector.
        using Row = Eigen::Array<float, (kF > 0 ? kF : Eigen::Dynamic), 1>;
        Eigen::Map<Row> pe(p + e * F, F), ge(g + e * F, F), me(m + e * F, F), ve(v + e * F, F);
        const Row gi = ge;
        ge.setZero();  // the gradient buffer is all zeros between steps
        me = d1 * me + (1 - b1) * gi;
        ve = d2 * ve + (1 - b2) * gi.square();
        pe -= step_size * me / (ve.sqrt() * inv_sqrt_c2 + eps);
      }
    }
  });
  return updated;
}

}  // namespace ngpmpc::recon
