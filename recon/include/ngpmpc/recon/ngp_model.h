#pragma once
// The parts of an instant-NGP style radiance field, written for a CPU: the multiresolution hash
// encoding, bias-free ReLU MLPs evaluated on column blocks of samples, the spherical-harmonics
// view encoding and Adam (dense for the MLPs, sparse and lazy for the hash tables). Written by
// hand because no Debian library offers a CPU hash-grid NeRF. The MLPs' products go through
// register-tiled kernels for their shapes (recon/src/mlp_gemm.h), the rest through Eigen.
//
// Layouts: a batch of n samples is a column-major matrix with one column per sample, so a block
// of consecutive samples is a contiguous `leftCols`/`middleCols` view and every layer is one
// matrix product.

#include <Eigen/Core>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "ngpmpc/common/parameters.h"

namespace ngpmpc::recon {

using MatrixXf = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic>;

struct HashEncodingConfig {
  int levels = 16;              ///< L
  int features_per_level = 2;   ///< F
  int log2_table_size = 19;     ///< T = 2^19 entries per level (instant-ngp's NeRF default)
  double base_resolution = 32;  ///< N_min across the encoding cube (the foreground is half of it)
  double finest_resolution = 4096;  ///< N_max (so 2048 across the foreground cube)
  /// Empty when every field is within its range (hashEncodingParameters()), else what is not.
  std::string validate() const;
};

/// The table of HashEncodingConfig's fields (parameters.h).
std::span<const Parameter<HashEncodingConfig>> hashEncodingParameters();

/// Multiresolution hash encoding of points in the unit cube (points outside it are hashed too).
/// Level l has resolution N_l = floor(N_min * b^l); levels whose (N_l + 1)^3 grid fits in the
/// table are indexed densely, the others by the spatial hash of Teschner et al.
class HashEncoding {
 public:
  explicit HashEncoding(const HashEncodingConfig& config, uint64_t seed);

  int outputDims() const { return levels_ * features_; }
  int levels() const { return levels_; }
  int features() const { return features_; }
  int64_t parameterCount() const { return int64_t(params_.size()); }
  double resolution(int level) const { return resolution_[level]; }
  bool isDense(int level) const { return dense_[level]; }
  std::vector<float>& parameters() { return params_; }
  const std::vector<float>& parameters() const { return params_; }
  int64_t levelOffset(int level) const { return offset_[level]; }  ///< in entries
  int64_t levelSize(int level) const { return size_[level]; }      ///< in entries

  /// Encodes one level of n points (xyz interleaved, unit-cube coordinates) into rows
  /// [level * F, level * F + F) of `out` (outputDims() x n, column-major).
  void forwardLevel(int level, const float* xyz, int64_t n, float* out) const;

  /// Adds d(loss)/d(table) for one level to `grad` (same layout as parameters(), all zeros
  /// where not touched) given this level's d(loss)/d(encoding) `d_out`: its F features of
  /// point i at d_out + i * stride (the level's rows of an outputDims() x n matrix with stride
  /// outputDims(), or one level's own F x n block with stride F). Sets the bit of every entry it
  /// touches in `touched_bits` (one bit per entry of the level). With `d_xyz` not null it also
  /// writes this level's d(loss)/d(xyz) (3 x n, overwritten), for the points whose entry of
  /// `xyz_wanted` is non-zero (every point when it is null; the others get 0).
  void backwardLevel(int level, const float* xyz, int64_t n, const float* d_out, int64_t stride,
                     float* grad, uint64_t* touched_bits, float* d_xyz,
                     const uint8_t* xyz_wanted = nullptr) const;

  /// All levels of n points, serially (used for dense density queries, one call per thread).
  void forward(const float* xyz, int64_t n, float* out) const;

 private:
  int levels_, features_;
  std::vector<double> resolution_;
  std::vector<char> dense_;
  std::vector<int64_t> offset_, size_;
  std::vector<float> params_;
};

/// Whether the MLPs' bfloat16 products run on the CPU's bfloat16 dot-product instructions in
/// this build (AVX-512 BF16), rather than the same arithmetic in float32.
bool mlpBf16Instructions();

/// A bias-free MLP with ReLU hidden layers and a linear output (instant-ngp's fully fused MLPs
/// have no biases either). Activations of a batch live in caller-owned buffers.
class Mlp {
 public:
  Mlp(int inputs, int hidden, int hidden_layers, int outputs, uint64_t seed);

  /// With bfloat16, the products of layers whose outputs are a multiple of 16 wide read their
  /// operands rounded to bfloat16 and sum in float32 (AVX-512 BF16 where the build has it; the
  /// same arithmetic otherwise). The weights, activations and gradients stay float32.
  void setBfloat16(bool on) { bf16_ = on; }
  bool bfloat16() const { return bf16_; }

  int inputs() const { return inputs_; }
  int outputs() const { return outputs_; }
  int hiddenLayers() const { return int(weights_.size()) - 1; }
  int hidden() const { return hidden_; }
  std::vector<MatrixXf>& weights() { return weights_; }
  const std::vector<MatrixXf>& weights() const { return weights_; }
  int64_t parameterCount() const;

  /// Per-block scratch: the activations of every hidden layer and the weight gradients.
  struct Workspace {
    std::vector<MatrixXf> hidden;  ///< hidden x capacity, post-ReLU
    std::vector<MatrixXf> d_hidden;
    std::vector<MatrixXf> d_weights;
    std::vector<MatrixXf> transposed;  ///< each layer's weights transposed, for backward
  };
  /// Scratch for blocks of up to `capacity` samples; without `for_backward` only the
  /// activations, which is all forward() needs (backward() then throws std::logic_error).
  Workspace makeWorkspace(int capacity, bool for_backward = true) const;

  /// out (outputs x n) = MLP(in (inputs x n)); keeps the activations in `ws`.
  void forward(const Eigen::Ref<const MatrixXf>& in, Eigen::Ref<MatrixXf> out, int n,
               Workspace& ws) const;
  /// Given d_out for the last forward(), sets ws.d_weights (overwritten) and, with d_in not
  /// null, d(loss)/d(input).
  void backward(const Eigen::Ref<const MatrixXf>& in, const Eigen::Ref<const MatrixXf>& d_out,
                int n, Workspace& ws, Eigen::Ref<MatrixXf>* d_in) const;

 private:
  int inputs_, hidden_, outputs_;
  bool bf16_ = false;
  std::vector<MatrixXf> weights_;
};

/// Volume rendering of one ray by alpha compositing (the seed paper's equations):
/// alpha_i = 1 - exp(-sigma_i dt_i), T_i = prod_{j<i} (1 - alpha_j),
/// C = sum_i T_i alpha_i c_i + T_n bg. Returns T_n; rgb holds 3 values per sample.
float compositeRay(const float* sigma, const float* dt, const float* rgb, int64_t n,
                   const float* bg, float* color);
/// Given g = dL/dC for the ray composited to `color`, writes dL/dsigma_i and dL/dc_i (3 per
/// sample) and returns nothing else: dC/dc_i = T_i alpha_i and
/// dC/dsigma_i = dt_i (T_{i+1} c_i - S_i), S_i the colour composited behind sample i.
void compositeRayBackward(const float* sigma, const float* dt, const float* rgb, int64_t n,
                          const float* color, const float* g, float* d_sigma, float* d_rgb);

/// The distortion loss of Mip-NeRF 360 on one ray, with t in metres:
/// L = sum_ij w_i w_j |m_i - m_j| + 1/3 sum_i w_i^2 dt_i, w_i = T_i alpha_i and m_i = t_i + dt_i /
/// 2 the middle of sample i. It is small only when a ray's weight sits in one short stretch, so it
/// drives haze out of free space. Returns L and adds scale * dL/dsigma_i to d_sigma (O(n)).
float distortionLoss(const float* sigma, const float* dt, const float* t, int64_t n, float scale,
                     float* d_sigma);

/// Real spherical harmonics up to degree 4 (16 values) of a unit direction.
void sphericalHarmonics16(float x, float y, float z, float* out);

struct AdamConfig {
  double learning_rate = 1e-2;
  double beta1 = 0.9, beta2 = 0.99, epsilon = 1e-15;
  double weight_decay = 0.0;
};

/// Dense Adam over a flat parameter array.
class DenseAdam {
 public:
  explicit DenseAdam(int64_t size = 0) : m_(size, 0.f), v_(size, 0.f) {}
  /// One step with gradient g; `step` counts from 1; lr overrides the configured rate. The
  /// parameters are this state's entries from `offset` on (a buffer updated in segments).
  void update(float* params, const float* grad, int64_t n, const AdamConfig& c, double lr,
              int64_t step, int64_t offset = 0);

 private:
  std::vector<float> m_, v_;
};

/// Adam over the hash-table entries a batch touched: the moments of an entry that was not
/// touched for k steps are decayed by beta^k when it is next touched, so untouched entries
/// cost nothing.
class SparseAdam {
 public:
  SparseAdam(int64_t entries, int features, double beta1 = 0.9, double beta2 = 0.99);
  /// Updates the entries of one level (`level_entries` of them, from entry_offset on) whose bit
  /// is set in touched_bits, in index order, then zeroes their gradients and clears the bits.
  /// The gradients of the entries not marked must be zero (as the encoding's backward leaves
  /// them). Returns the number of entries updated.
  int64_t update(float* params, float* grad, uint64_t* touched_bits, int64_t level_entries,
                 int64_t entry_offset, const AdamConfig& c, double lr, uint32_t step);

 private:
  static constexpr int kDecayTable = 4096;
  int features_;
  std::vector<float> m_, v_;
  std::vector<uint32_t> last_;
  double beta1_, beta2_;
  std::vector<float> decay1_, decay2_;
};

}  // namespace ngpmpc::recon
