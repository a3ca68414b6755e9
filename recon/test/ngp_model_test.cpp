// Gradient checks against finite differences, determinism, bad datasets.

#include <gtest/gtest.h>
#include <tbb/global_control.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <random>

#include "mlp_gemm.h"
#include "ngp_test_util.h"
#include "ngpmpc/recon/ngp_model.h"
#include "ngpmpc/recon/reconstruct.h"
#include "ngpmpc/recon/trainer.h"

namespace ngpmpc::recon {
namespace {

HashEncodingConfig smallHash(int features = 2) {
  HashEncodingConfig c;
  c.levels = 6;
  c.features_per_level = features;
  c.log2_table_size = 10;  // levels above 8 cells are hashed
  c.base_resolution = 3;
  c.finest_resolution = 40;
  return c;
}

// loss = sum_s sum_d weight(d, s) * enc(d, s), so dloss/denc = weight.
double encodingLoss(const HashEncoding& e, const std::vector<float>& xyz, const MatrixXf& weight) {
  const int64_t n = int64_t(xyz.size() / 3);
  MatrixXf enc(e.outputDims(), n);
  e.forward(xyz.data(), n, enc.data());
  return double((enc.array() * weight.array()).sum());
}

// Every feature count the kernels are compiled for (1, 2, 4, 8) and one taken at run time (3).
class HashEncodingGradients : public ::testing::TestWithParam<int> {};

TEST_P(HashEncodingGradients, MatchFiniteDifferences) {
  HashEncoding e(smallHash(GetParam()), 3);
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> u(0.02f, 0.98f), g(-1.f, 1.f);
  for (float& p : e.parameters()) p = g(rng);  // large enough for the position gradient
  const int n = 40;
  // Coordinates at least two finite-difference steps from every level's cell faces, so that a
  // central difference never crosses a kink of the trilinear interpolation.
  const float h_xyz = 1e-4f;
  auto clearOfFaces = [&](float v) {
    for (int l = 0; l < e.levels(); ++l) {
      const double pos = double(v) * e.resolution(l) + 0.5, frac = pos - std::floor(pos);
      const double margin = 2.0 * h_xyz * e.resolution(l);
      if (frac < margin || frac > 1.0 - margin) return false;
    }
    return true;
  };
  std::vector<float> xyz(3 * n);
  for (float& v : xyz) {
    v = u(rng);
    while (!clearOfFaces(v)) v = u(rng);
  }
  MatrixXf weight(e.outputDims(), n);
  for (int64_t i = 0; i < weight.size(); ++i) weight.data()[i] = g(rng);

  std::vector<float> grad(e.parameters().size(), 0.f);
  std::vector<float> d_xyz_total(3 * n, 0.f);
  for (int l = 0; l < e.levels(); ++l) {
    std::vector<uint64_t> bits((e.levelSize(l) + 63) / 64, 0);
    std::vector<float> d_xyz(3 * n);
    e.backwardLevel(l, xyz.data(), n, weight.data() + l * e.features(), e.outputDims(), grad.data(),
                    bits.data(), d_xyz.data());
    for (int i = 0; i < 3 * n; ++i) d_xyz_total[i] += d_xyz[i];
    // Asked for the position gradient of every third point only: those are the same, the
    // others 0, and the table's gradient is the same.
    {
      std::vector<uint8_t> wanted(n);
      for (int i = 0; i < n; ++i) wanted[i] = i % 3 == 0;
      std::vector<float> grad_some(e.parameters().size(), 0.f), d_xyz_some(3 * n, 1.f);
      std::vector<uint64_t> bits_some(bits.size(), 0);
      e.backwardLevel(l, xyz.data(), n, weight.data() + l * e.features(), e.outputDims(),
                      grad_some.data(), bits_some.data(), d_xyz_some.data(), wanted.data());
      for (int i = 0; i < 3 * n; ++i)
        ASSERT_EQ(d_xyz_some[i], wanted[i / 3] ? d_xyz[i] : 0.f) << "level " << l << ", " << i;
      for (int64_t k = e.levelOffset(l) * e.features();
           k < (e.levelOffset(l) + e.levelSize(l)) * e.features(); ++k)
        ASSERT_EQ(grad_some[size_t(k)], grad[size_t(k)]) << k;
    }
    // The marked entries are those with a gradient (40 samples: two whole groups of corners and
    // a part one), and no bit past the level's end is set.
    int64_t marked = 0;
    for (int64_t k = 0; k < int64_t(bits.size()) * 64; ++k) {
      const bool bit = (bits[size_t(k >> 6)] >> (k & 63)) & 1;
      if (k >= e.levelSize(l)) {
        ASSERT_FALSE(bit) << "level " << l << " entry " << k;
        continue;
      }
      bool nonzero = false;
      for (int f = 0; f < e.features(); ++f)
        nonzero |= grad[size_t((e.levelOffset(l) + k) * e.features() + f)] != 0.f;
      ASSERT_EQ(bit, nonzero) << "level " << l << " entry " << k;
      marked += bit;
    }
    EXPECT_GT(marked, 0);
  }
  // Table entries: the loss is linear in them, so central differences are exact up to rounding.
  int checked = 0;
  for (size_t i = 0; i < grad.size(); i += 37) {
    const float keep = e.parameters()[i];
    const float h = 1e-2f;
    e.parameters()[i] = keep + h;
    const double up = encodingLoss(e, xyz, weight);
    e.parameters()[i] = keep - h;
    const double down = encodingLoss(e, xyz, weight);
    e.parameters()[i] = keep;
    EXPECT_NEAR(grad[i], (up - down) / (2 * h), 2e-3) << "entry " << i;
    ++checked;
  }
  EXPECT_GT(checked, 100);
  // Positions: trilinear interpolation is smooth inside a cell; a small step stays inside.
  for (int i = 0; i < 3 * n; i += 5) {
    const float keep = xyz[i];
    const float h = h_xyz;
    xyz[i] = keep + h;
    const double up = encodingLoss(e, xyz, weight);
    xyz[i] = keep - h;
    const double down = encodingLoss(e, xyz, weight);
    xyz[i] = keep;
    const double fd = (up - down) / (2 * h);
    EXPECT_NEAR(d_xyz_total[i], fd, 0.02 * std::max(1.0, std::abs(fd))) << "coordinate " << i;
  }
}

INSTANTIATE_TEST_SUITE_P(FeatureCounts, HashEncodingGradients, ::testing::Values(1, 2, 3, 4, 8));

// The MLP kernels against Eigen's products, over row counts with and without a 64-row band,
// inner sizes from 1 to past a tile, and sample counts around the kernels' tile widths, inside
// larger column strides.
TEST(MlpGemm, MatchesEigen) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-1.f, 1.f);
  auto random = [&](int r, int c) {
    MatrixXf m(r, c);
    for (int64_t i = 0; i < m.size(); ++i) m.data()[i] = u(rng);
    return m;
  };
  for (const int M : {16, 32, 48, 64, 80, 112})
    for (const int K : {1, 3, 16, 33})
      for (const int n : {1, 5, 6, 7, 13, 25, 30}) {
        const MatrixXf A = random(M, K), X = random(K + 2, n + 3), mask = random(M + 1, n);
        const MatrixXf Xn = X.topRows(K).leftCols(n);
        MatrixXf Y = MatrixXf::Constant(M + 5, n, 9.f);
        gemm::product(A.data(), M, K, X.data(), X.rows(), Y.data(), Y.rows(), n, false);
        const MatrixXf expect = A * Xn;
        EXPECT_LT((Y.topRows(M) - expect).cwiseAbs().maxCoeff(), 1e-4f)
            << M << " " << K << " " << n;
        EXPECT_EQ(Y.row(M).maxCoeff(), 9.f);  // rows past M are left alone
        gemm::product(A.data(), M, K, X.data(), X.rows(), Y.data(), Y.rows(), n, true);
        EXPECT_LT((Y.topRows(M) - expect.cwiseMax(0.f)).cwiseAbs().maxCoeff(), 1e-4f);
        gemm::product(A.data(), M, K, X.data(), X.rows(), Y.data(), Y.rows(), n, false, mask.data(),
                      mask.rows());
        const MatrixXf masked = (mask.topRows(M).array() > 0.f).select(expect, 0.f);
        EXPECT_LT((Y.topRows(M) - masked).cwiseAbs().maxCoeff(), 1e-4f);
        // Outer sums: D (M x K) = Ys Xs^T with Ys (M x n).
        const MatrixXf Ys = random(M + 3, n);
        MatrixXf D(M, K);
        gemm::outerSum(Ys.data(), M, Ys.rows(), X.data(), K, X.rows(), n, D.data());
        const MatrixXf outer = Ys.topRows(M) * Xn.transpose();
        EXPECT_LT((D - outer).cwiseAbs().maxCoeff(), 1e-4f) << M << " " << K << " " << n;
      }
}

// The bfloat16 kernels: on operands that bfloat16 holds exactly and sums that float32 holds
// exactly (small integers) they equal the float32 kernels exactly; on random operands they equal
// float32 arithmetic on the operands rounded to bfloat16, up to the order of the sums, and stay
// within bfloat16's rounding of the float32 result.
TEST(MlpGemm, Bfloat16ProductsAreFloat32ProductsOfRoundedOperands) {
  std::printf("bfloat16 instructions in this build: %s\n", gemm::bf16Instructions() ? "yes" : "no");
  EXPECT_EQ(gemm::roundToBf16(1.f + 1.f / 256), 1.f);  // a tie: to even
  EXPECT_EQ(gemm::roundToBf16(1.f + 3.f / 256), 1.f + 4.f / 256);
  EXPECT_EQ(gemm::roundToBf16(-2.5f), -2.5f);
  EXPECT_TRUE(std::isnan(gemm::roundToBf16(std::nanf(""))));
  EXPECT_EQ(gemm::roundToBf16(INFINITY), INFINITY);
  std::mt19937 rng(11);
  std::uniform_int_distribution<int> small(-8, 8);
  std::uniform_real_distribution<float> u(-1.f, 1.f);
  using gemm::Precision;
  for (const int M : {16, 32, 64, 80})
    for (const int K : {1, 2, 3, 16, 33, 64})
      for (const int n : {1, 2, 7, 13, 25, 30}) {
        MatrixXf A(M, K), X(K + 2, n + 3), mask(M, n), Ys(M + 3, n);
        for (auto* m : {&A, &X, &Ys})
          for (int64_t i = 0; i < m->size(); ++i) m->data()[i] = float(small(rng));
        for (int64_t i = 0; i < mask.size(); ++i) mask.data()[i] = u(rng);
        MatrixXf Y32(M, n), Y16(M, n), D32(M, K), D16(M, K);
        for (const bool relu : {false, true}) {
          gemm::product(A.data(), M, K, X.data(), X.rows(), Y32.data(), M, n, relu);
          gemm::product(A.data(), M, K, X.data(), X.rows(), Y16.data(), M, n, relu, nullptr, 0,
                        Precision::kBfloat16);
          EXPECT_EQ(Y16, Y32) << M << " " << K << " " << n;
        }
        gemm::product(A.data(), M, K, X.data(), X.rows(), Y32.data(), M, n, false, mask.data(), M);
        gemm::product(A.data(), M, K, X.data(), X.rows(), Y16.data(), M, n, false, mask.data(), M,
                      Precision::kBfloat16);
        EXPECT_EQ(Y16, Y32);
        gemm::outerSum(Ys.data(), M, Ys.rows(), X.data(), K, X.rows(), n, D32.data());
        gemm::outerSum(Ys.data(), M, Ys.rows(), X.data(), K, X.rows(), n, D16.data(),
                       Precision::kBfloat16);
        EXPECT_EQ(D16, D32) << M << " " << K << " " << n;

        // Random operands: against double arithmetic on the rounded operands, and near float32.
        for (auto* m : {&A, &X, &Ys})
          for (int64_t i = 0; i < m->size(); ++i) m->data()[i] = u(rng);
        auto rounded = [](const MatrixXf& m) {
          return m.unaryExpr([](float v) { return gemm::roundToBf16(v); }).cast<double>().eval();
        };
        const Eigen::MatrixXd Ar = rounded(A), Xr = rounded(X.topRows(K).leftCols(n)),
                              Yr = rounded(Ys.topRows(M));
        gemm::product(A.data(), M, K, X.data(), X.rows(), Y16.data(), M, n, false, nullptr, 0,
                      Precision::kBfloat16);
        const Eigen::MatrixXd exact = Ar * Xr;
        EXPECT_LT((Y16.cast<double>() - exact).cwiseAbs().maxCoeff(), 1e-5 * K);
        const MatrixXf full = A * X.topRows(K).leftCols(n);
        EXPECT_LT((Y16 - full).cwiseAbs().maxCoeff(), 0.01f * std::sqrt(float(K)));
        gemm::outerSum(Ys.data(), M, Ys.rows(), X.data(), K, X.rows(), n, D16.data(),
                       Precision::kBfloat16);
        EXPECT_LT((D16.cast<double>() - Yr * Xr.transpose()).cwiseAbs().maxCoeff(), 1e-5 * n);
      }
}

class SparseAdamFeatures : public ::testing::TestWithParam<int> {};

TEST_P(SparseAdamFeatures, MatchesDenseAdamWhenEveryEntryIsTouched) {
  const int entries = 64, F = GetParam();
  std::vector<float> dense(entries * F, 0.5f), sparse = dense, grad(entries * F);
  DenseAdam d(entries * F);
  SparseAdam s(entries, F);
  AdamConfig c;
  std::vector<uint64_t> bits(1, ~uint64_t(0));
  std::mt19937 rng(5);
  std::normal_distribution<float> g;
  for (uint32_t step = 1; step <= 20; ++step) {
    for (float& v : grad) v = g(rng);
    std::vector<float> sparse_grad = grad;
    d.update(dense.data(), grad.data(), entries * F, c, 1e-2, step);
    ASSERT_EQ(s.update(sparse.data(), sparse_grad.data(), bits.data(), entries, 0, c, 1e-2, step),
              entries);
    // The sparse update leaves the gradient buffer zeroed and the bits clear.
    for (float v : sparse_grad) ASSERT_EQ(v, 0.f);
    ASSERT_EQ(bits[0], 0u);
    bits[0] = ~uint64_t(0);
  }
  for (int i = 0; i < entries * F; ++i) EXPECT_NEAR(sparse[i], dense[i], 1e-5) << i;
}

INSTANTIATE_TEST_SUITE_P(FeatureCounts, SparseAdamFeatures, ::testing::Values(1, 2, 3, 4, 8));

// A word with many entries marked is updated whole. Step 1 marks all of word 0; step 2 every
// third of them, so the others hold moments when their word is updated whole: they must stay
// exactly where step 1 left them. A sparse word and the part-used last word beside it take the
// per-entry path. Every marked entry moves as dense Adam moves it alone.
TEST(SparseAdam, AWholeWordUpdateLeavesItsUnmarkedEntriesAlone) {
  const int entries = 150, F = 2;
  std::vector<std::vector<int>> marked(2);
  for (int e = 0; e < 64; ++e) marked[0].push_back(e);
  for (int e = 0; e < 64; e += 3) marked[1].push_back(e);  // 22 of word 0
  for (auto& m : marked) {
    m.push_back(70);
    for (int e = 128; e < 150; ++e) m.push_back(e);  // the last word, 22 of its 22
  }
  std::vector<float> params(entries * F, 0.5f), after_first;
  SparseAdam s(entries, F);
  const AdamConfig c;
  auto gradient = [](uint32_t step, int i) { return 0.1f * float(step) + 0.01f * float(i); };
  for (uint32_t step = 1; step <= 2; ++step) {
    std::vector<float> grad(entries * F, 0.f);
    std::vector<uint64_t> bits(3, 0);
    for (int e : marked[step - 1]) {
      bits[size_t(e >> 6)] |= uint64_t(1) << (e & 63);
      for (int f = 0; f < F; ++f) grad[e * F + f] = gradient(step, e * F + f);
    }
    ASSERT_EQ(s.update(params.data(), grad.data(), bits.data(), entries, 0, c, 1e-2, step),
              int64_t(marked[step - 1].size()));
    for (float g : grad) ASSERT_EQ(g, 0.f);
    if (step == 1) after_first = params;
  }
  auto in = [](const std::vector<int>& m, int e) {
    return std::find(m.begin(), m.end(), e) != m.end();
  };
  for (int e = 0; e < entries; ++e)
    for (int f = 0; f < F; ++f) {
      const int i = e * F + f;
      if (!in(marked[1], e)) {
        EXPECT_EQ(params[i], in(marked[0], e) ? after_first[i] : 0.5f) << e;
        continue;
      }
      std::vector<float> one = {0.5f};
      DenseAdam d(1);
      for (uint32_t step = 1; step <= 2; ++step) {
        std::vector<float> g = {gradient(step, i)};
        d.update(one.data(), g.data(), 1, c, 1e-2, step);
      }
      EXPECT_NEAR(params[i], one[0], 1e-6f) << e;
    }
}

// Entries marked in three different words of the bit set, one of them the last, part-used
// word: only they move (each as dense Adam would move it alone), their gradients are zeroed, and
// the bits are cleared; every other entry and gradient is left as it was.
TEST(SparseAdam, UpdatesOnlyTheMarkedEntries) {
  const int entries = 150, F = 2;
  const std::vector<int> marked = {3, 64, 149};
  std::vector<float> params(entries * F, 0.5f), grad(entries * F, 0.f);
  for (int e = 0; e < entries * F; ++e) grad[e] = 0.25f + 0.001f * float(e);
  std::vector<uint64_t> bits(3, 0);
  for (int e : marked) bits[size_t(e >> 6)] |= uint64_t(1) << (e & 63);
  const std::vector<float> grad_before = grad;
  SparseAdam s(entries, F);
  AdamConfig c;
  EXPECT_EQ(s.update(params.data(), grad.data(), bits.data(), entries, 0, c, 1e-2, 1),
            int64_t(marked.size()));
  for (uint64_t w : bits) EXPECT_EQ(w, 0u);
  for (int e = 0; e < entries; ++e) {
    const bool is_marked = std::find(marked.begin(), marked.end(), e) != marked.end();
    for (int f = 0; f < F; ++f) {
      const int i = e * F + f;
      if (is_marked) {
        std::vector<float> one = {0.5f}, g = {grad_before[i]};
        DenseAdam d(1);
        d.update(one.data(), g.data(), 1, c, 1e-2, 1);
        EXPECT_FLOAT_EQ(params[i], one[0]) << e;
        EXPECT_EQ(grad[i], 0.f) << e;
      } else {
        EXPECT_EQ(params[i], 0.5f) << e;
        EXPECT_EQ(grad[i], grad_before[i]) << e;
      }
    }
  }
}

TEST(HashEncoding, CoarseLevelsAreDenseFineLevelsHashed) {
  HashEncoding e(smallHash(), 3);
  EXPECT_TRUE(e.isDense(0));
  EXPECT_FALSE(e.isDense(e.levels() - 1));
  EXPECT_EQ(e.levelSize(e.levels() - 1), 1 << 10);
  EXPECT_DOUBLE_EQ(e.resolution(0), 3);
  EXPECT_DOUBLE_EQ(e.resolution(e.levels() - 1), 40);
}

TEST(Mlp, GradientsMatchFiniteDifferences) {
  const Mlp mlp0(5, 8, 2, 3, 11);
  Mlp mlp = mlp0;
  const int n = 7;
  std::mt19937 rng(2);
  std::normal_distribution<float> g;
  MatrixXf in(5, n), weight(3, n);
  for (int64_t i = 0; i < in.size(); ++i) in.data()[i] = g(rng);
  for (int64_t i = 0; i < weight.size(); ++i) weight.data()[i] = g(rng);
  auto loss = [&](const Mlp& m, const MatrixXf& x) {
    Mlp::Workspace ws = m.makeWorkspace(n, /*for_backward=*/false);
    MatrixXf out(3, n);
    m.forward(x, out, n, ws);
    return double((out.array() * weight.array()).sum());
  };
  Mlp::Workspace ws = mlp.makeWorkspace(n);
  MatrixXf out(3, n), d_in(5, n);
  mlp.forward(in, out, n, ws);
  Eigen::Ref<MatrixXf> d_in_ref(d_in);
  // A forward-only workspace gives the same outputs and refuses backward.
  Mlp::Workspace forward_only = mlp.makeWorkspace(n, /*for_backward=*/false);
  MatrixXf out_forward_only(3, n);
  mlp.forward(in, out_forward_only, n, forward_only);
  EXPECT_EQ(out_forward_only, out);
  EXPECT_THROW(mlp.backward(in, weight, n, forward_only, &d_in_ref), std::logic_error);
  mlp.backward(in, weight, n, ws, &d_in_ref);
  const double h = 1e-3;
  for (size_t l = 0; l < mlp.weights().size(); ++l)
    for (int64_t i = 0; i < mlp.weights()[l].size(); ++i) {
      const float keep = mlp.weights()[l].data()[i];
      mlp.weights()[l].data()[i] = float(keep + h);
      const double up = loss(mlp, in);
      mlp.weights()[l].data()[i] = float(keep - h);
      const double down = loss(mlp, in);
      mlp.weights()[l].data()[i] = keep;
      EXPECT_NEAR(ws.d_weights[l].data()[i], (up - down) / (2 * h), 5e-3)
          << "layer " << l << " weight " << i;
    }
  for (int64_t i = 0; i < in.size(); ++i) {
    MatrixXf x = in;
    x.data()[i] += float(h);
    const double up = loss(mlp, x);
    x.data()[i] -= float(2 * h);
    const double down = loss(mlp, x);
    EXPECT_NEAR(d_in.data()[i], (up - down) / (2 * h), 5e-3) << "input " << i;
  }
}

TEST(Compositing, GradientsMatchFiniteDifferences) {
  const int n = 12;
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  std::vector<float> sigma(n), dt(n), rgb(3 * n);
  for (int i = 0; i < n; ++i) {
    sigma[i] = 50.f + 400.f * u(rng);
    dt[i] = 0.001f + 0.002f * u(rng);
  }
  for (float& c : rgb) c = u(rng);
  const float bg[3] = {0.2f, 0.5f, 0.8f}, g[3] = {0.7f, -1.3f, 0.4f};
  auto loss = [&](const std::vector<float>& s, const std::vector<float>& c) {
    float col[3];
    compositeRay(s.data(), dt.data(), c.data(), n, bg, col);
    return double(g[0] * col[0] + g[1] * col[1] + g[2] * col[2]);
  };
  float color[3];
  const float T = compositeRay(sigma.data(), dt.data(), rgb.data(), n, bg, color);
  EXPECT_GT(T, 0.f);
  EXPECT_LT(T, 1.f);
  std::vector<float> d_sigma(n), d_rgb(3 * n);
  compositeRayBackward(sigma.data(), dt.data(), rgb.data(), n, color, g, d_sigma.data(),
                       d_rgb.data());
  for (int i = 0; i < n; ++i) {
    std::vector<float> s = sigma;
    const float h = 0.05f;
    s[i] = sigma[i] + h;
    const double up = loss(s, rgb);
    s[i] = sigma[i] - h;
    const double down = loss(s, rgb);
    EXPECT_NEAR(d_sigma[i], (up - down) / (2 * h), 2e-5) << "sigma " << i;
  }
  for (int i = 0; i < 3 * n; ++i) {
    std::vector<float> c = rgb;
    const float h = 1e-2f;
    c[i] = rgb[i] + h;
    const double up = loss(sigma, c);
    c[i] = rgb[i] - h;
    const double down = loss(sigma, c);
    EXPECT_NEAR(d_rgb[i], (up - down) / (2 * h), 1e-4) << "rgb " << i;
  }
}

TEST(DistortionLoss, GradientsMatchFiniteDifferences) {
  const int n = 16;
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  std::vector<double> sigma(n), dt(n), t(n);
  double at = 0.3;
  for (int i = 0; i < n; ++i) {
    sigma[i] = 20.0 + 300.0 * u(rng);
    dt[i] = 0.002 + 0.004 * u(rng);
    t[i] = at;
    at += dt[i] + (i == 7 ? 0.05 : 0.0);  // a gap, as after skipped empty cells
  }
  auto loss = [&](const std::vector<double>& s) {
    // Straight from the definition, O(n^2), in double precision.
    std::vector<double> w(n), m(n);
    double T = 1;
    for (int i = 0; i < n; ++i) {
      w[i] = T * (1 - std::exp(-s[i] * dt[i]));
      m[i] = t[i] + 0.5 * dt[i];
      T -= w[i];
    }
    double L = 0;
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) L += w[i] * w[j] * std::abs(m[i] - m[j]);
      L += w[i] * w[i] * dt[i] / 3;
    }
    return L;
  };
  std::vector<float> sf(sigma.begin(), sigma.end()), dtf(dt.begin(), dt.end()),
      tf(t.begin(), t.end()), d_sigma(n, 0.5f);
  const float scale = 2.f;
  const float L = distortionLoss(sf.data(), dtf.data(), tf.data(), n, scale, d_sigma.data());
  EXPECT_NEAR(L, loss(sigma), 1e-6);
  EXPECT_GT(L, 0.f);
  for (int i = 0; i < n; ++i) {
    std::vector<double> s = sigma;
    const double h = 1e-3;
    s[i] = sigma[i] + h;
    const double up = loss(s);
    s[i] = sigma[i] - h;
    const double down = loss(s);
    // d_sigma started at 0.5: the gradient is added, scaled.
    EXPECT_NEAR(d_sigma[i] - 0.5f, scale * (up - down) / (2 * h), 1e-6) << "sigma " << i;
  }
  // One opaque sample carries all the weight: nothing left to move.
  const float one_s = 1e5f, one_dt = 0.01f, one_t = 0.5f;
  float d_one = 0;
  EXPECT_NEAR(distortionLoss(&one_s, &one_dt, &one_t, 1, 1.f, &d_one), one_dt / 3, 1e-7);
}

TrainerConfig tinyConfig() {
  TrainerConfig c;
  c.hash.levels = 8;
  c.hash.log2_table_size = 14;
  c.hash.finest_resolution = 256;
  c.iterations = 40;
  c.samples_per_batch = 8192;
  c.occupancy_resolution = 32;
  c.cascades = 2;
  c.occupancy_interval = 8;
  c.occupancy_cells_per_update = 2048;
  c.pose_start_fraction = 0.5;
  return c;
}

std::vector<float> trainAndProbe(const std::filesystem::path& scan, int threads,
                                 std::vector<double>* losses) {
  tbb::global_control limit(tbb::global_control::max_allowed_parallelism, threads);
  const ScanDataset d = readTransformsJson(scan);
  const TrainerConfig c = tinyConfig();
  auto t =
      makeCpuTrainer(c, loadTrainingData(scan, d),
                     SceneBox::aroundWorkspace(Eigen::AlignedBox3d(
                         Eigen::Vector3d(0.35, -0.15, 0.0), Eigen::Vector3d(0.65, 0.15, 0.15))));
  for (int i = 0; i < c.iterations; ++i) {
    t->step();
    losses->push_back(t->stats().loss);
  }
  std::vector<float> xyz, sigma(50);
  for (int i = 0; i < 50; ++i) {
    xyz.push_back(0.4f + 0.004f * float(i));
    xyz.push_back(0.01f * float(i % 7) - 0.03f);
    xyz.push_back(0.002f * float(i));
  }
  t->density(xyz.data(), 50, sigma.data());
  for (const Eigen::Isometry3d& T : t->refinedPoses())
    for (int a = 0; a < 3; ++a) sigma.push_back(float(T.translation()[a]));
  return sigma;
}

TEST(CpuTrainer, FixedSeedGivesIdenticalResultsOnAnyThreadCount) {
  const auto scan = test::renderSphereScan("ngpmpc_determinism", 6, 64, 48);
  std::vector<double> l1, l2, l3;
  const std::vector<float> a = trainAndProbe(scan, 1, &l1);
  const std::vector<float> b = trainAndProbe(scan, 1, &l2);
  const std::vector<float> c = trainAndProbe(scan, 2, &l3);
  EXPECT_EQ(l1, l2);
  EXPECT_EQ(a, b);
  EXPECT_EQ(l1, l3);
  EXPECT_EQ(a, c);
  // It learns: the loss of the last steps is below that of the first ones.
  EXPECT_LT(l1.back() + l1[l1.size() - 2], l1[0] + l1[1]);
}

// The sparsity loss makes density that the images do not need cost something: after the same
// steps, the air above the sphere is emptier with it than without.
TEST(CpuTrainer, SparsityLossEmptiesTheAir) {
  const auto scan = test::renderSphereScan("ngpmpc_sparsity", 6, 64, 48);
  const ScanDataset d = readTransformsJson(scan);
  auto airDensity = [&](double weight) {
    TrainerConfig c = tinyConfig();
    c.sparsity_weight = weight;
    auto t =
        makeCpuTrainer(c, loadTrainingData(scan, d),
                       SceneBox::aroundWorkspace(Eigen::AlignedBox3d(
                           Eigen::Vector3d(0.35, -0.15, 0.0), Eigen::Vector3d(0.65, 0.15, 0.15))));
    for (int i = 0; i < c.iterations; ++i) t->step();
    std::vector<float> xyz, sigma(100);
    for (int i = 0; i < 100; ++i) {
      xyz.push_back(0.38f + 0.0024f * float(i));
      xyz.push_back(0.01f * float(i % 11) - 0.05f);
      xyz.push_back(0.125f);  // above the sphere (top at 0.1 m), below the box's top
    }
    t->density(xyz.data(), 100, sigma.data());
    double mean = 0;
    for (float s : sigma) mean += s;
    return mean / 100;
  };
  const double without = airDensity(0), with = airDensity(1e-2);
  EXPECT_LT(with, 0.75 * without) << "without " << without << " with " << with;
}

TEST(CpuTrainer, RefusesBadConfiguration) {
  TrainerConfig c;
  c.samples_per_batch = 10;
  TrainingData d;
  d.views.resize(1);
  EXPECT_THROW(makeCpuTrainer(c, d, SceneBox{}), std::invalid_argument);
  EXPECT_THROW(makeCpuTrainer(TrainerConfig{}, TrainingData{}, SceneBox{}), std::invalid_argument);
  TrainerConfig s;
  s.sparsity_weight = -1;
  EXPECT_NE(s.validate().find("sparsity_weight"), std::string::npos);
  s = TrainerConfig{};
  s.exposure_learning_rate = 1;
  EXPECT_NE(s.validate().find("exposure_learning_rate"), std::string::npos);
}

// --- bad datasets ------------------------------------------------------------------------------

class BadDataset : public ::testing::Test {
 protected:
  void SetUp() override {
    // One folder per test: ctest runs these as separate processes at the same time.
    const std::string test_name = ::testing::UnitTest::GetInstance()->current_test_info()->name();
    scan_ = test::renderSphereScan("ngpmpc_bad_dataset_" + test_name, 3, 32, 24);
    std::ifstream in(scan_);
    original_ = nlohmann::json::parse(in);
  }
  // Writes a modified copy of transforms.json beside the images and loads it.
  std::string loadError(const std::function<void(nlohmann::json&)>& edit) {
    nlohmann::json j = original_;
    edit(j);
    const auto path = scan_.parent_path() / "edited.json";
    std::ofstream(path) << j.dump();
    try {
      const ScanDataset d = readTransformsJson(path);
      loadTrainingData(path, d);
    } catch (const std::exception& e) {
      return e.what();
    }
    return "";
  }
  std::filesystem::path scan_;
  nlohmann::json original_;
};

TEST_F(BadDataset, MissingImagesAreSkippedUntilTooFewAreLeft) {
  // One of three missing: skipped, the other two load (instant-ngp's datasets list frames that
  // were pruned by hand).
  nlohmann::json j = original_;
  j["frames"][1]["file_path"] = "images/nope.png";
  const auto path = scan_.parent_path() / "one_missing.json";
  std::ofstream(path) << j.dump();
  const TrainingData data = loadTrainingData(path, readTransformsJson(path));
  EXPECT_EQ(data.views.size(), 2u);
  ASSERT_EQ(data.skipped_frames.size(), 1u);
  EXPECT_EQ(data.skipped_frames[0], "images/nope.png");
  // Two of three missing: too few left, and the error says how many and which.
  const std::string e = loadError([](nlohmann::json& j) {
    j["frames"][0]["file_path"] = "images/gone.png";
    j["frames"][1]["file_path"] = "images/nope.png";
  });
  EXPECT_NE(e.find("1 of 3 frames have an image; at least 2"), std::string::npos) << e;
  EXPECT_NE(e.find("images/gone.png"), std::string::npos) << e;
}

TEST_F(BadDataset, ImageNamesWithoutExtensionFindTheirFile) {
  // instant-ngp's synthetic scenes list "./train/r_0" for ./train/r_0.png.
  nlohmann::json j = original_;
  std::string name = j["frames"][0]["file_path"];
  j["frames"][0]["file_path"] = name.substr(0, name.rfind('.'));
  const auto path = scan_.parent_path() / "no_extension.json";
  std::ofstream(path) << j.dump();
  EXPECT_EQ(loadTrainingData(path, readTransformsJson(path)).views.size(), 3u);
}

TEST_F(BadDataset, UnreadableImage) {
  std::ofstream(scan_.parent_path() / "images" / "garbage.png") << "not an image";
  const std::string e =
      loadError([](nlohmann::json& j) { j["frames"][2]["file_path"] = "images/garbage.png"; });
  EXPECT_NE(e.find("frames[2].file_path"), std::string::npos) << e;
  EXPECT_NE(e.find("not a readable image"), std::string::npos) << e;
}

TEST_F(BadDataset, SizeMismatch) {
  const std::string e = loadError([](nlohmann::json& j) { j["w"] = 40; });
  EXPECT_NE(e.find("frames[0]"), std::string::npos) << e;
  EXPECT_NE(e.find("32x24"), std::string::npos) << e;
  EXPECT_NE(e.find("40x24"), std::string::npos) << e;
}

TEST_F(BadDataset, NonFiniteMatrix) {
  const std::string e =
      loadError([](nlohmann::json& j) { j["frames"][1]["transform_matrix"][0][3] = "nan"; });
  EXPECT_NE(e.find("frames[1].transform_matrix"), std::string::npos) << e;
  EXPECT_NE(e.find("finite"), std::string::npos) << e;
}

TEST_F(BadDataset, NonRigidMatrix) {
  const std::string e =
      loadError([](nlohmann::json& j) { j["frames"][0]["transform_matrix"][0][0] = 2.0; });
  EXPECT_NE(e.find("frames[0].transform_matrix"), std::string::npos) << e;
  EXPECT_NE(e.find("orthonormal"), std::string::npos) << e;
}

TEST_F(BadDataset, NoFrames) {
  const std::string e = loadError([](nlohmann::json& j) { j["frames"] = nlohmann::json::array(); });
  EXPECT_NE(e.find("frames"), std::string::npos) << e;
  EXPECT_NE(e.find("non-empty"), std::string::npos) << e;
}

TEST_F(BadDataset, UnsupportedCameraModel) {
  const std::string e = loadError([](nlohmann::json& j) { j["camera_model"] = "OPENCV_FISHEYE"; });
  EXPECT_NE(e.find("camera_model"), std::string::npos) << e;
  EXPECT_NE(e.find("OPENCV_FISHEYE"), std::string::npos) << e;
}

TEST_F(BadDataset, GoodDatasetLoads) {
  EXPECT_EQ(loadError([](nlohmann::json&) {}), "");
}

// --- reading frames reduced ---------------------------------------------------------------------

TEST(CameraIntrinsics, DownscaledProjectsEveryPointToTheReducedPixel) {
  CameraIntrinsics k = CameraIntrinsics::fromFov(641, 479, 70);
  k.cx = 300.2;
  k.k1 = -0.12;
  k.k2 = 0.03;
  const CameraIntrinsics r = k.downscaled(3);
  EXPECT_EQ(r.width, 213);  // the partial last block is dropped
  EXPECT_EQ(r.height, 159);
  EXPECT_EQ(r.k1, k.k1);
  for (const Eigen::Vector3d& p : {Eigen::Vector3d(0.1, -0.05, 0.7), Eigen::Vector3d(-0.3, 0.2, 1)})
    EXPECT_LT((r.project(p) - k.project(p) / 3).norm(), 1e-9);
}

// The budget picks the smallest factor that fits; an explicit factor is kept as given.
TEST(FrameDownscale, SmallestFactorWithinTheBudget) {
  ReconstructOptions o;
  EXPECT_EQ(frameDownscale(o, 120, 640, 480), 1);    // 0.1 GiB: full size
  EXPECT_EQ(frameDownscale(o, 300, 3840, 2160), 3);  // 7 GiB at full size, 1.9 at 1/2
  o.frame_memory_bytes = 1 << 20;
  EXPECT_EQ(frameDownscale(o, 10000, 64, 48), 6);  // over budget still; 1/7 leaves 6 rows
  o.downscale = 2;
  EXPECT_EQ(frameDownscale(o, 300, 3840, 2160), 2);
  // The memory estimate counts the frames at the reduced size.
  o.downscale = 0;
  o.frame_memory_bytes = 1ull << 30;
  const Eigen::AlignedBox3d box(Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(0.3, 0.3, 0.2));
  EXPECT_LT(estimateMemory(o, box, 300, 3840, 2160).frames_bytes, 1.25 * (1ull << 30) + 1);
}

// A box of any size gets a density grid within the voxel budget, at the voxel it implies; the
// default tabletop grid is left as it is.
TEST(GridBudget, ALargeBoxGetsACoarserVoxelAndTheTabletopKeepsItsOwn) {
  ReconstructOptions o;
  const Eigen::AlignedBox3d tabletop(Eigen::Vector3d(0.25, -0.3, 0),
                                     Eigen::Vector3d(0.85, 0.2, 0.18));
  EXPECT_TRUE(applyGridBudget(o, tabletop).empty());
  EXPECT_DOUBLE_EQ(o.extraction.mesh_voxel_m, 0.002);
  // The 3 m box of an instant-ngp scene: 1520^3 voxels at 2 mm.
  const Eigen::AlignedBox3d room(Eigen::Vector3d::Constant(-1.5), Eigen::Vector3d::Constant(1.5));
  const std::vector<std::string> said = applyGridBudget(o, room);
  ASSERT_EQ(said.size(), 1u);
  EXPECT_NE(said[0].find("over the budget of 134 M (--max-grid-voxels)"), std::string::npos)
      << said[0];
  const GridSpec grid = densityGridSpec(esdfGridSpec(o, room), room, o.extraction);
  EXPECT_LE(uint64_t(grid.size()), o.max_grid_voxels);
  EXPECT_GT(uint64_t(grid.size()), o.max_grid_voxels / 2);  // not coarser than it needs
  EXPECT_NEAR(o.extraction.mesh_voxel_m, 0.006, 0.0005);
  // An --esdf-voxel grid is held to the same budget.
  ReconstructOptions e;
  e.esdf_voxel_m = 0.001;
  ASSERT_EQ(applyGridBudget(e, room).size(), 2u);
  EXPECT_LE(uint64_t(esdfGridSpec(e, room).size()), e.max_grid_voxels);
}

// The cameras' common view: a ring looking at one point gives a box about it, sized by what a
// frame holds at their distance; parallel axes (a forward-facing capture) still give a box ahead.
TEST(FindWorkspace, RingOfCamerasAndForwardFacingCapture) {
  ScanDataset d;
  d.intrinsics = CameraIntrinsics::fromFov(640, 480, 60);
  const Eigen::Vector3d target(1.0, -2.0, 0.5);
  for (int i = 0; i < 24; ++i) {
    const double a = 2 * M_PI * i / 24;
    ScanFrame f;
    f.T_base_camera =
        lookAt(target + Eigen::Vector3d(0.8 * std::cos(a), 0.8 * std::sin(a), 0.6), target);
    d.frames.push_back(f);
  }
  const FoundWorkspace ring = findWorkspace(d);
  EXPECT_LT((ring.box.center() - target).norm(), 1e-6) << ring.box.center().transpose();
  // 1 m away, half the 45 deg vertical field of view: a half side of tan(22.5 deg) m.
  EXPECT_NEAR(0.5 * ring.box.sizes().x(), std::tan(0.5 * 2 * std::atan(240.0 / d.intrinsics.fy)),
              1e-6);
  EXPECT_NE(ring.how.find("optical axes"), std::string::npos);
  // Clipped to instant-ngp's box where the file has one.
  d.ngp_box = Eigen::AlignedBox3d(Eigen::Vector3d(0, -3, 0.45), Eigen::Vector3d(2, -1, 3));
  EXPECT_NEAR(findWorkspace(d).box.min().z(), 0.45, 1e-12);
  ScanDataset fwd;
  fwd.intrinsics = d.intrinsics;
  for (int i = 0; i < 5; ++i) {
    ScanFrame f;
    f.T_base_camera.translation() = Eigen::Vector3d(0.1 * i, 0, 0);  // all looking along +z
    fwd.frames.push_back(f);
  }
  const FoundWorkspace ahead = findWorkspace(fwd);
  EXPECT_GT(ahead.box.center().z(), 0.05);
  EXPECT_NE(ahead.how.find("nearly parallel"), std::string::npos);
}

class ReducedFrames : public BadDataset {
 protected:
  // The scan's images re-encoded as JPEG (the libjpeg reduced-decode path) in a copy of
  // transforms.json.
  std::filesystem::path jpegCopy() {
    nlohmann::json j = original_;
    for (auto& f : j["frames"]) {
      const std::string png = f["file_path"];
      const std::string jpg = png.substr(0, png.size() - 4) + ".jpg";
      cv::imwrite((scan_.parent_path() / jpg).string(),
                  cv::imread((scan_.parent_path() / png).string(), cv::IMREAD_COLOR),
                  {cv::IMWRITE_JPEG_QUALITY, 98});
      f["file_path"] = jpg;
    }
    const auto path = scan_.parent_path() / "jpeg.json";
    std::ofstream(path) << j.dump();
    return path;
  }
  // Mean absolute difference (8-bit levels) between a reduced view and the full view averaged
  // over factor x factor blocks.
  static double blockError(const cv::Mat& full, const cv::Mat& reduced, int factor) {
    cv::Mat want;
    cv::resize(full(cv::Rect(0, 0, reduced.cols * factor, reduced.rows * factor)), want,
               reduced.size(), 0, 0, cv::INTER_AREA);
    cv::Mat diff;
    cv::absdiff(want, reduced, diff);
    const cv::Scalar m = cv::mean(diff);
    return (m[0] + m[1] + m[2]) / 3;
  }
};

TEST_F(ReducedFrames, PngAndJpegAreReadAsBlockAveragesWithTheirIntrinsics) {
  for (const std::filesystem::path& path : {scan_, jpegCopy()}) {
    const ScanDataset d = readTransformsJson(path);
    const TrainingData full = loadTrainingData(path, d);
    const TrainingData half = loadTrainingData(path, d, 2);
    EXPECT_EQ(half.intrinsics.width, 16) << path;
    EXPECT_EQ(half.intrinsics.height, 12);
    EXPECT_DOUBLE_EQ(half.intrinsics.fx, full.intrinsics.fx / 2);
    EXPECT_DOUBLE_EQ(half.intrinsics.cy, full.intrinsics.cy / 2);
    ASSERT_EQ(half.views.size(), full.views.size());
    for (size_t n = 0; n < full.views.size(); ++n) {
      EXPECT_EQ(half.views[n].rgb.size(), cv::Size(16, 12));
      EXPECT_EQ(half.views[n].rgb.type(), CV_8UC3);
      // PNG: the same block average; JPEG: libjpeg's scaled DCT, within a few levels of it.
      EXPECT_LT(blockError(full.views[n].rgb, half.views[n].rgb, 2), 4.0) << path << " " << n;
    }
  }
}

TEST_F(ReducedFrames, SizeAndFactorErrorsNameTheFieldAndTheLimit) {
  const std::filesystem::path jpeg = jpegCopy();
  nlohmann::json j = nlohmann::json::parse(std::ifstream(jpeg));
  j["w"] = 40;  // the JPEG header says 32: not read reduced, and the full decode names the size
  const auto edited = scan_.parent_path() / "jpeg_w40.json";
  std::ofstream(edited) << j.dump();
  try {
    loadTrainingData(edited, readTransformsJson(edited), 2);
    ADD_FAILURE() << "a 32x24 JPEG loaded as 40x24";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("image is 32x24 but the intrinsics (w, h) say 40x24"),
              std::string::npos)
        << e.what();
  }
  try {
    loadTrainingData(scan_, readTransformsJson(scan_), 4);  // 8 x 6 pixels
    ADD_FAILURE() << "a factor leaving 8 x 6 pixels was accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("downscale: 4"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("8 x 8"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace ngpmpc::recon
