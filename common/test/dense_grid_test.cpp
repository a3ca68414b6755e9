#include <gtest/gtest.h>

#include <fstream>
#include <random>

#include "ngpmpc/common/dense_grid.h"
#include "ngpmpc/common/esdf_vdb.h"

namespace ngpmpc {
namespace {

const std::filesystem::path kDir = std::filesystem::temp_directory_path() / "ngpmpc_grid_test";

DenseGrid linearField(const GridSpec& spec) {
  DenseGrid g(spec);
  for (int i = 0; i < spec.dims.x(); ++i)
    for (int j = 0; j < spec.dims.y(); ++j)
      for (int k = 0; k < spec.dims.z(); ++k) {
        const Eigen::Vector3d p = spec.point(i, j, k);
        g.at(i, j, k) = float(0.3 * p.x() - 0.2 * p.y() + 0.5 * p.z() - 0.1);
      }
  return g;
}

TEST(DenseGrid, TrilinearIsExactOnLinearFieldsAndInfiniteOutside) {
  const GridSpec spec = GridSpec::cellCentres({0, -0.3, 0}, {0.75, 0.3, 0.225}, {30, 25, 9});
  const DenseGrid g = linearField(spec);
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> u(0, 1);
  for (int n = 0; n < 1000; ++n) {
    const Eigen::Vector3d p =
        spec.origin_m +
        Eigen::Vector3d(u(rng) * 29, u(rng) * 24, u(rng) * 8).cwiseProduct(spec.voxel_size_m);
    float value;
    Eigen::Vector3f grad;
    ASSERT_TRUE(g.sampleWithGradient(p, &value, &grad));
    EXPECT_NEAR(value, 0.3 * p.x() - 0.2 * p.y() + 0.5 * p.z() - 0.1, 1e-6);
    EXPECT_NEAR(grad.x(), 0.3, 1e-4);
    EXPECT_NEAR(grad.y(), -0.2, 1e-4);
    EXPECT_NEAR(grad.z(), 0.5, 1e-4);
  }
  EXPECT_TRUE(std::isinf(g.sample(spec.origin_m - spec.voxel_size_m)));
  EXPECT_FALSE(g.contains(spec.point(29, 24, 8) + Eigen::Vector3d(1e-4, 0, 0)));
  EXPECT_TRUE(g.contains(spec.point(29, 24, 8)));
  EXPECT_EQ(g.sample(spec.point(3, 4, 5)), g.at(3, 4, 5));
}

TEST(DenseGrid, CoveringGridIsCentredOnTheBox) {
  const GridSpec s = GridSpec::covering({0, 0, 0}, {0.105, 0.1, 0.1}, 0.01);
  EXPECT_EQ(s.dims, Eigen::Vector3i(11, 10, 10));
  EXPECT_NEAR(s.origin_m.x() + 5 * 0.01, 0.0525, 1e-12);
}

TEST(DenseGrid, FileRoundTripAndBadFiles) {
  std::filesystem::create_directories(kDir);
  const GridSpec spec = GridSpec::cellCentres({0, 0, 0}, {1, 2, 3}, {4, 5, 6});
  const DenseGrid g = linearField(spec);
  writeDenseGrid(kDir / "g.esdf", g);
  const DenseGrid r = readDenseGrid(kDir / "g.esdf");
  EXPECT_EQ(r.values(), g.values());
  EXPECT_EQ(r.spec().origin_m, spec.origin_m);
  EXPECT_EQ(r.spec().voxel_size_m, spec.voxel_size_m);
  std::ofstream(kDir / "bad.esdf") << "NOTAGRID";
  EXPECT_THROW(readDenseGrid(kDir / "bad.esdf"), std::runtime_error);
  // Truncated data.
  {
    std::ifstream in(kDir / "g.esdf", std::ios::binary);
    std::string bytes((std::istreambuf_iterator<char>(in)), {});
    std::ofstream(kDir / "short.esdf", std::ios::binary) << bytes.substr(0, bytes.size() - 8);
  }
  try {
    readDenseGrid(kDir / "short.esdf");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("truncated data"), std::string::npos) << e.what();
  }
  DenseGrid nan = g;
  nan.values()[7] = std::numeric_limits<float>::quiet_NaN();
  writeDenseGrid(kDir / "nan.esdf", nan);
  try {
    readDenseGrid(kDir / "nan.esdf");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("value 7 is not finite"), std::string::npos) << e.what();
  }
}

TEST(EsdfVdb, RoundTripKeepsAnisotropicVoxelsAndValues) {
  std::filesystem::create_directories(kDir);
  const GridSpec spec = GridSpec::cellCentres({0.125, -0.3, 0}, {0.875, 0.3, 0.225}, {30, 25, 9});
  const DenseGrid g = linearField(spec);
  writeEsdfVdb(kDir / "g.vdb", g);
  const DenseGrid r = readEsdf(kDir / "g.vdb");
  EXPECT_EQ(r.spec().dims, spec.dims);
  EXPECT_TRUE(r.spec().origin_m.isApprox(spec.origin_m, 1e-12));
  EXPECT_TRUE(r.spec().voxel_size_m.isApprox(spec.voxel_size_m, 1e-12));
  EXPECT_EQ(r.values(), g.values());
  std::ofstream(kDir / "junk.vdb") << "junk";
  EXPECT_THROW(readEsdf(kDir / "junk.vdb"), std::runtime_error);
}

}  // namespace
}  // namespace ngpmpc
