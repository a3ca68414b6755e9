#include "mlp_gemm.h"

#include <cstring>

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

// kRows x 16 rows of Y for kCols consecutive samples: the accumulators stay in registers over
// the whole K loop.
template <int kRows, int kCols>
inline void productTile(const float* A, int M, int K, const float* X, int64_t ldx, float* Y,
                        int64_t ldy, bool relu, const float* mask, int64_t ldm) {
  Vec acc[kRows][kCols];
  for (int r = 0; r < kRows; ++r)
    for (int j = 0; j < kCols; ++j) acc[r][j] = Vec{};
  for (int k = 0; k < K; ++k) {
    Vec a[kRows];
    for (int r = 0; r < kRows; ++r) a[r] = load(A + int64_t(k) * M + kLanes * r);
    for (int j = 0; j < kCols; ++j) {
      const float x = X[j * ldx + k];
      for (int r = 0; r < kRows; ++r) acc[r][j] += a[r] * x;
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

template <int kRows>
void productRows(const float* A, int M, int K, const float* X, int64_t ldx, float* Y, int64_t ldy,
                 int64_t n, bool relu, const float* mask, int64_t ldm) {
  // kRows x kCols accumulators: 24 of the 32 vector registers, the rest hold A's column.
  constexpr int kCols = kRows >= 4 ? 6 : kRows == 2 ? 12 : 24;
  int64_t s = 0;
  for (; s + kCols <= n; s += kCols)
    productTile<kRows, kCols>(A, M, K, X + s * ldx, ldx, Y + s * ldy, ldy, relu,
                              mask ? mask + s * ldm : nullptr, ldm);
  for (; s < n; ++s)
    productTile<kRows, 1>(A, M, K, X + s * ldx, ldx, Y + s * ldy, ldy, relu,
                          mask ? mask + s * ldm : nullptr, ldm);
}

template <int kRows, int kCols>
inline void outerTile(const float* Y, int64_t ldy, const float* X, int64_t ldx, int64_t n, float* D,
                      int M) {
  Vec acc[kRows][kCols];
  for (int r = 0; r < kRows; ++r)
    for (int j = 0; j < kCols; ++j) acc[r][j] = Vec{};
  for (int64_t s = 0; s < n; ++s) {
    Vec y[kRows];
    for (int r = 0; r < kRows; ++r) y[r] = load(Y + s * ldy + kLanes * r);
    for (int j = 0; j < kCols; ++j) {
      const float x = X[s * ldx + j];
      for (int r = 0; r < kRows; ++r) acc[r][j] += y[r] * x;
    }
  }
  for (int j = 0; j < kCols; ++j)
    for (int r = 0; r < kRows; ++r) store(D + int64_t(j) * M + kLanes * r, acc[r][j]);
}

template <int kRows>
void outerRows(const float* Y, int M, int64_t ldy, const float* X, int K, int64_t ldx, int64_t n,
               float* D) {
  // Columns of D per tile: 4 (and 8, 16) divide the inner sizes of these MLPs (16, 32, 64), so
  // no column takes the one-column tail.
  constexpr int kCols = kRows >= 4 ? 4 : kRows == 2 ? 8 : 16;
  int k = 0;
  for (; k + kCols <= K; k += kCols) outerTile<kRows, kCols>(Y, ldy, X + k, ldx, n, D + k * M, M);
  for (; k < K; ++k) outerTile<kRows, 1>(Y, ldy, X + k, ldx, n, D + k * M, M);
}

}  // namespace

void product(const float* A, int M, int K, const float* X, int64_t ldx, float* Y, int64_t ldy,
             int64_t n, bool relu, const float* mask, int64_t ldm) {
  // Row bands of 64, then 32, then 16, each over all samples.
  int m = 0;
  for (; m + 4 * kLanes <= M; m += 4 * kLanes)
    productRows<4>(A + m, M, K, X, ldx, Y + m, ldy, n, relu, mask ? mask + m : nullptr, ldm);
  for (; m + 2 * kLanes <= M; m += 2 * kLanes)
    productRows<2>(A + m, M, K, X, ldx, Y + m, ldy, n, relu, mask ? mask + m : nullptr, ldm);
  for (; m < M; m += kLanes)
    productRows<1>(A + m, M, K, X, ldx, Y + m, ldy, n, relu, mask ? mask + m : nullptr, ldm);
}

void outerSum(const float* Y, int M, int64_t ldy, const float* X, int K, int64_t ldx, int64_t n,
              float* D) {
  int m = 0;
  for (; m + 4 * kLanes <= M; m += 4 * kLanes) outerRows<4>(Y + m, M, ldy, X, K, ldx, n, D + m);
  for (; m + 2 * kLanes <= M; m += 2 * kLanes) outerRows<2>(Y + m, M, ldy, X, K, ldx, n, D + m);
  for (; m < M; m += kLanes) outerRows<1>(Y + m, M, ldy, X, K, ldx, n, D + m);
}

}  // namespace ngpmpc::recon::gemm
