#pragma once
// The two matrix products of the MLPs' training, written for their shapes: a small weight
// matrix (rows a multiple of 16, at most a few hundred columns, held in L1) against a block of a
// few hundred sample columns. Eigen's general product packs both operands on every call and
// reaches about a third of this machine's FMA bound on these shapes (docs/BENCHMARKS.md); these
// keep whole 16-float rows of the output in registers and read the weights and samples in place.
//
// Matrices are column-major; `ld*` is the distance between columns in floats. The vector type
// is GCC's, so a machine without AVX-512 gets the same code in narrower registers.

#include <cstdint>

namespace ngpmpc::recon::gemm {

/// How a product reads its operands. kBfloat16: every operand rounded to bfloat16 (to nearest,
/// ties to even), the products summed in float32 two terms at a time: AVX-512 BF16's VDPBF16PS
/// where the build has it, else the same rounding with float32 arithmetic (bfloat16 products are
/// exact in float32). Results are float32 either way; the inputs in memory stay float32.
enum class Precision { kFloat32, kBfloat16 };

/// Whether kBfloat16 runs on the CPU's bfloat16 dot-product instructions in this build.
bool bf16Instructions();

/// Whether the kernels take an output of `rows` rows (a multiple of 16).
inline bool supports(int rows) { return rows > 0 && rows % 16 == 0; }

/// Y (M x n) = A (M x K, columns M apart) X (K x n). With `relu`, negative results become 0;
/// with `mask` (M x n, columns ldm apart) not null, results where mask <= 0 become 0 (the
/// gradient through a ReLU whose output was `mask`). M must be supported().
void product(const float* A, int M, int K, const float* X, int64_t ldx, float* Y, int64_t ldy,
             int64_t n, bool relu, const float* mask = nullptr, int64_t ldm = 0,
             Precision precision = Precision::kFloat32);

/// D (M x K, columns M apart) = sum over the n samples of Y(:, s) X(:, s)^T, with Y (M x n) and
/// X (K x n). Overwrites D. M must be supported().
void outerSum(const float* Y, int M, int64_t ldy, const float* X, int K, int64_t ldx, int64_t n,
              float* D, Precision precision = Precision::kFloat32);

/// Rounds to bfloat16 (to nearest, ties to even) and back: the value kBfloat16 reads.
float roundToBf16(float x);

}  // namespace ngpmpc::recon::gemm
