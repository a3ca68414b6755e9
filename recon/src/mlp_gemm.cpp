#include "mlp_gemm.h"

#include <cstring>
#include <vector>

#if defined(__AVX512BF16__)
#include <immintrin.h>
#endif

// The 64-byte vectors below never cross a call boundary that another translation unit sees (the
// helpers are internal and inlined), so GCC's note that passing them changed ABI without AVX-512
// (a generic -DNGPMPC_NATIVE=OFF build) does not apply.
#pragma GCC diagnostic ignored "-Wpsabi"

namespace ngpmpc::recon::gemm {
namespace {

using Vec = float __attribute__((vector_size(64)));  // 16 floats
constexpr int kLanes = 16;

inline Vec load(const float* p) {
  Vec v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline void store(float* p, Vec v) { std::memcpy(p, &v, sizeof v); }

// --- bfloat16 operands --------------------------------------------------------------------
// Operands are packed in pairs along the summed index: one 32-bit word holds two bfloat16
// values, the even index in its low half, as VDPBF16PS reads them. A 16-lane vector of words
// holds 16 rows of two consecutive terms; a broadcast word holds the other operand's two.

using Words = uint32_t __attribute__((vector_size(64)));  // 16 words
inline Words loadWords(const uint32_t* p) {
  Words v;
  std::memcpy(&v, p, sizeof v);
  return v;
}

// A float's bits rounded to bfloat16 in the high half (to nearest, ties to even; NaN stays
// NaN), for scalars and for 16 lanes at once.
template <typename U>
inline U roundedBits(const U& b) {
  const U r = (b + 0x7fffu + ((b >> 16) & 1u)) & 0xffff0000u;
  return ((b & 0x7fffffffu) > 0x7f800000u) ? ((b | 0x00400000u) & 0xffff0000u) : r;
}
inline uint32_t bf16Bits(float x) {
  uint32_t b;
  std::memcpy(&b, &x, sizeof b);
  return roundedBits(b) >> 16;
}
inline uint32_t pairBits(float even, float odd) { return bf16Bits(even) | (bf16Bits(odd) << 16); }

// out[i] = the pair (even[i], odd[i]), for i < count; odd null reads zeros.
void packPairs(const float* even, const float* odd, int64_t count, uint32_t* out) {
  int64_t i = 0;
  for (; i + kLanes <= count; i += kLanes) {
    Words e, o = Words{};
    std::memcpy(&e, even + i, sizeof e);
    if (odd) std::memcpy(&o, odd + i, sizeof o);
    const Words w = (roundedBits(e) >> 16) | roundedBits(o);
    std::memcpy(out + i, &w, sizeof w);
  }
  for (; i < count; ++i) out[i] = pairBits(even[i], odd ? odd[i] : 0.f);
}

// out[k] = the pair (x[2k], x[2k + 1]) for k < K / 2, and (x[K - 1], 0) when K is odd.
void packAdjacent(const float* x, int K, uint32_t* out) {
  using Pairs = uint64_t __attribute__((vector_size(64)));  // 8 pairs of floats
  using Narrow = uint32_t __attribute__((vector_size(32)));
  int k = 0;
  for (; 2 * k + 16 <= K; k += 8) {
    Words b;
    std::memcpy(&b, x + 2 * k, sizeof b);
    const Words r = roundedBits(b);
    Pairs p;
    std::memcpy(&p, &r, sizeof p);
    const Narrow w = __builtin_convertvector((p >> 16) | (p >> 32), Narrow);
    std::memcpy(out + k, &w, sizeof w);
  }
  for (; 2 * k + 1 < K; ++k) out[k] = pairBits(x[2 * k], x[2 * k + 1]);
  if (K % 2) out[k] = pairBits(x[K - 1], 0.f);
}

// acc + (the two products of a's and x's bfloat16 pairs), lane by lane.
inline Vec dotPairs(Vec acc, Words a, uint32_t x) {
#if defined(__AVX512BF16__)
  __m512bh av, xv;
  const __m512i xw = _mm512_set1_epi32(int(x));
  std::memcpy(&av, &a, sizeof av);
  std::memcpy(&xv, &xw, sizeof xv);
  __m512 r;
  std::memcpy(&r, &acc, sizeof r);
  r = _mm512_dpbf16_ps(r, av, xv);
  std::memcpy(&acc, &r, sizeof acc);
  return acc;
#else
  // The same products, exact in float32, added one at a time (odd term first).
  const Words a_lo = a << 16, a_hi = a & 0xffff0000u;
  Vec lo, hi;
  std::memcpy(&lo, &a_lo, sizeof lo);
  std::memcpy(&hi, &a_hi, sizeof hi);
  const uint32_t x_lo = x << 16, x_hi = x & 0xffff0000u;
  float xl, xh;
  std::memcpy(&xl, &x_lo, sizeof xl);
  std::memcpy(&xh, &x_hi, sizeof xh);
  acc += hi * xh;
  acc += lo * xl;
  return acc;
#endif
}

// Per-thread packing buffers (the kernels run inside the trainer's parallel loops).
struct PackBuffers {
  std::vector<uint32_t> a, x;
};
PackBuffers& packBuffers() {
  thread_local PackBuffers buffers;
  return buffers;
}

// How the tiles below read their operands. Float32 reads floats, one term of the sum per
// multiply-add. Bf16 reads words that each hold two bfloat16 terms (packed by the callers
// below), two terms per multiply-add; its index runs over the pairs.
struct Float32 {
  using Element = float;
  using Lanes = Vec;
  static Lanes loadLanes(const float* p) { return load(p); }
  static Vec madd(Vec acc, Vec a, float x) { return acc + a * x; }
};
struct Bf16 {
  using Element = uint32_t;
  using Lanes = Words;
  static Lanes loadLanes(const uint32_t* p) { return loadWords(p); }
  static Vec madd(Vec acc, Words a, uint32_t x) { return dotPairs(acc, a, x); }
};

// kRows x 16 rows of Y for kCols consecutive samples: the accumulators stay in registers over
// the whole K loop (K terms, or K pairs of terms for Bf16).
template <typename T, int kRows, int kCols>
inline void productTile(const typename T::Element* A, int M, int K, const typename T::Element* X,
                        int64_t ldx, float* Y, int64_t ldy, bool relu, const float* mask,
                        int64_t ldm) {
  Vec acc[kRows][kCols];
  for (int r = 0; r < kRows; ++r)
    for (int j = 0; j < kCols; ++j) acc[r][j] = Vec{};
  for (int k = 0; k < K; ++k) {
    typename T::Lanes a[kRows];
    for (int r = 0; r < kRows; ++r) a[r] = T::loadLanes(A + int64_t(k) * M + kLanes * r);
    for (int j = 0; j < kCols; ++j) {
      const typename T::Element x = X[j * ldx + k];
      for (int r = 0; r < kRows; ++r) acc[r][j] = T::madd(acc[r][j], a[r], x);
    }
  }
  for (int j = 0; j < kCols; ++j)
    for (int r = 0; r < kRows; ++r) {
      Vec y = acc[r][j];
      if (relu) y = y > 0 ? y : 0;
      if (mask) y = load(mask + j * ldm + kLanes * r) > 0 ? y : 0;
      store(Y + j * ldy + kLanes * r, y);
    }
}

template <typename T, int kRows>
void productRows(const typename T::Element* A, int M, int K, const typename T::Element* X,
                 int64_t ldx, float* Y, int64_t ldy, int64_t n, bool relu, const float* mask,
                 int64_t ldm) {
  // kRows x kCols accumulators: 24 of the 32 vector registers, the rest hold A's column.
  constexpr int kCols = kRows >= 4 ? 6 : kRows == 2 ? 12 : 24;
  int64_t s = 0;
  for (; s + kCols <= n; s += kCols)
    productTile<T, kRows, kCols>(A, M, K, X + s * ldx, ldx, Y + s * ldy, ldy, relu,
                                 mask ? mask + s * ldm : nullptr, ldm);
  for (; s < n; ++s)
    productTile<T, kRows, 1>(A, M, K, X + s * ldx, ldx, Y + s * ldy, ldy, relu,
                             mask ? mask + s * ldm : nullptr, ldm);
}

// Row bands of 64, then 32, then 16, each over all samples.
template <typename T>
void productBands(const typename T::Element* A, int M, int K, const typename T::Element* X,
                  int64_t ldx, float* Y, int64_t ldy, int64_t n, bool relu, const float* mask,
                  int64_t ldm) {
  int m = 0;
  for (; m + 4 * kLanes <= M; m += 4 * kLanes)
    productRows<T, 4>(A + m, M, K, X, ldx, Y + m, ldy, n, relu, mask ? mask + m : nullptr, ldm);
  for (; m + 2 * kLanes <= M; m += 2 * kLanes)
    productRows<T, 2>(A + m, M, K, X, ldx, Y + m, ldy, n, relu, mask ? mask + m : nullptr, ldm);
  for (; m < M; m += kLanes)
    productRows<T, 1>(A + m, M, K, X, ldx, Y + m, ldy, n, relu, mask ? mask + m : nullptr, ldm);
}

// kRows x 16 rows and kCols columns of D, summed over n samples (or pairs of samples).
template <typename T, int kRows, int kCols>
inline void outerTile(const typename T::Element* Y, int64_t ldy, const typename T::Element* X,
                      int64_t ldx, int64_t n, float* D, int M) {
  Vec acc[kRows][kCols];
  for (int r = 0; r < kRows; ++r)
    for (int j = 0; j < kCols; ++j) acc[r][j] = Vec{};
  for (int64_t s = 0; s < n; ++s) {
    typename T::Lanes y[kRows];
    for (int r = 0; r < kRows; ++r) y[r] = T::loadLanes(Y + s * ldy + kLanes * r);
    for (int j = 0; j < kCols; ++j) {
      const typename T::Element x = X[s * ldx + j];
      for (int r = 0; r < kRows; ++r) acc[r][j] = T::madd(acc[r][j], y[r], x);
    }
  }
  for (int j = 0; j < kCols; ++j)
    for (int r = 0; r < kRows; ++r) store(D + int64_t(j) * M + kLanes * r, acc[r][j]);
}

// Bands of 32 rows: a 64-row band's 4 x 4 tile reads its four rows of Y again for each column
// of D (GCC folds them into the multiply-adds), four loads per four multiply-adds, where the
// 2 x 8 tile keeps its two rows in registers. Columns of D per tile: 8 (and 16) divide the inner
// sizes of these MLPs (16, 32, 64), so no column takes the one-column tail.
template <typename T>
void outerBands(const typename T::Element* Y, int M, int64_t ldy, const typename T::Element* X,
                int K, int64_t ldx, int64_t n, float* D) {
  auto band = [&]<int kRows>(int m) {
    constexpr int kCols = kRows == 2 ? 8 : 16;
    int k = 0;
    for (; k + kCols <= K; k += kCols)
      outerTile<T, kRows, kCols>(Y + m, ldy, X + k, ldx, n, D + int64_t(k) * M + m, M);
    for (; k < K; ++k) outerTile<T, kRows, 1>(Y + m, ldy, X + k, ldx, n, D + int64_t(k) * M + m, M);
  };
  int m = 0;
  for (; m + 2 * kLanes <= M; m += 2 * kLanes) band.template operator()<2>(m);
  for (; m < M; m += kLanes) band.template operator()<1>(m);
}

// Y = A X on bfloat16 operands: A packed as words[pair * M + row], X as words[sample * Kp +
// pair], Kp the pairs of the K terms (the last padded with a zero).
void productBf16(const float* A, int M, int K, const float* X, int64_t ldx, float* Y, int64_t ldy,
                 int64_t n, bool relu, const float* mask, int64_t ldm) {
  const int Kp = (K + 1) / 2;
  PackBuffers& b = packBuffers();
  b.a.resize(size_t(Kp) * M);
  b.x.resize(size_t(n) * Kp);
  for (int k = 0; k < Kp; ++k) {
    const float* even = A + int64_t(2 * k) * M;
    packPairs(even, 2 * k + 1 < K ? even + M : nullptr, M, &b.a[size_t(k) * M]);
  }
  for (int64_t j = 0; j < n; ++j) packAdjacent(X + j * ldx, K, &b.x[size_t(j) * Kp]);
  productBands<Bf16>(b.a.data(), M, Kp, b.x.data(), Kp, Y, ldy, n, relu, mask, ldm);
}

// D = Y X^T on bfloat16 operands, summed over pairs of samples: Y packed as words[pair * M +
// row], X as words[pair * K + column].
void outerSumBf16(const float* Y, int M, int64_t ldy, const float* X, int K, int64_t ldx, int64_t n,
                  float* D) {
  const int64_t np = (n + 1) / 2;
  PackBuffers& b = packBuffers();
  b.a.resize(size_t(np) * M);
  b.x.resize(size_t(np) * K);
  for (int64_t s = 0; s < np; ++s) {
    const bool odd = 2 * s + 1 < n;
    const float *y0 = Y + 2 * s * ldy, *x0 = X + 2 * s * ldx;
    packPairs(y0, odd ? y0 + ldy : nullptr, M, &b.a[size_t(s) * M]);
    packPairs(x0, odd ? x0 + ldx : nullptr, K, &b.x[size_t(s) * K]);
  }
  outerBands<Bf16>(b.a.data(), M, M, b.x.data(), K, K, np, D);
}

}  // namespace

bool bf16Instructions() {
#if defined(__AVX512BF16__)
  return true;
#else
  return false;
#endif
}

float roundToBf16(float x) {
  const uint32_t b = bf16Bits(x) << 16;
  float r;
  std::memcpy(&r, &b, sizeof r);
  return r;
}

void product(const float* A, int M, int K, const float* X, int64_t ldx, float* Y, int64_t ldy,
             int64_t n, bool relu, const float* mask, int64_t ldm, Precision precision) {
  if (precision == Precision::kBfloat16) {
    productBf16(A, M, K, X, ldx, Y, ldy, n, relu, mask, ldm);
    return;
  }
  productBands<Float32>(A, M, K, X, ldx, Y, ldy, n, relu, mask, ldm);
}

void outerSum(const float* Y, int M, int64_t ldy, const float* X, int K, int64_t ldx, int64_t n,
              float* D, Precision precision) {
  if (precision == Precision::kBfloat16) {
    outerSumBf16(Y, M, ldy, X, K, ldx, n, D);
    return;
  }
  outerBands<Float32>(Y, M, ldy, X, K, ldx, n, D);
}

}  // namespace ngpmpc::recon::gemm
