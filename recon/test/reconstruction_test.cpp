// End to end on an analytic scene: a textured sphere on a plane, 40 small views, the whole
// reconstruction chain at the default extraction; the sphere's radius comes back within 3 mm.
// 2000 steps (1500 left two side directions 5.1-5.4 mm short; docs/notes/results-history.md).

#include <gtest/gtest.h>

#include <fstream>

#include "ngp_test_util.h"
#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/recon/reconstruct.h"

namespace ngpmpc::recon {
namespace {

// Where the ESDF changes sign walking from `from` along `dir` (the first crossing), in metres.
double zeroCrossing(const DenseGrid& esdf, const Eigen::Vector3d& from, const Eigen::Vector3d& dir,
                    double length) {
  const double step = 2e-4;
  float prev = esdf.sample(from);
  for (double s = step; s <= length; s += step) {
    const float v = esdf.sample(from + s * dir);
    if ((prev < 0) != (v < 0)) return s - step + step * prev / (prev - v);
    prev = v;
  }
  return std::nan("");
}

TEST(Reconstruction, TexturedSphereRadiusWithin3mm) {
  const auto scan = test::renderSphereScan("ngpmpc_sphere_scan", 40, 160, 120);
  ReconstructOptions o;
  o.trainer.iterations = 2000;
  o.trainer.samples_per_batch = 1 << 14;
  o.esdf_voxel_m = 0.002;
  o.holdout_every = 10;
  const auto out = std::filesystem::temp_directory_path() / "ngpmpc_sphere_out";
  std::filesystem::remove_all(out);
  const nlohmann::json report = reconstruct(scan, o, out);
  for (const char* f : {"mesh.ply", "esdf.vdb", "esdf.esdf", "report.json"})
    EXPECT_TRUE(std::filesystem::is_regular_file(out / f)) << f;
  EXPECT_EQ(report["frames"]["held_out"], 4);
  EXPECT_GT(double(report["held_out_psnr_db"]), 20.0);
  EXPECT_GT(int(report["mesh"]["triangles"]), 1000);
  EXPECT_LT(double(report["mesh"]["open_boundary_edge_share_in_workspace"]), 0.01);
  for (const char* t : {"train_s", "density_s", "mesh_s", "visibility_s", "esdf_s", "total_s"})
    EXPECT_TRUE(report["timings"].contains(t)) << t;

  const DenseGrid esdf = readEsdf(out / "esdf.vdb");
  const Eigen::Vector3d centre(0.5, 0.0, 0.05);
  EXPECT_LT(esdf.sample(centre), -0.03f);  // the inside is solid
  double sum = 0;
  int n = 0;
  for (int i = 0; i < 8; ++i) {
    const double a = 2 * M_PI * i / 8;
    const double r = zeroCrossing(esdf, centre, Eigen::Vector3d(std::cos(a), std::sin(a), 0), 0.09);
    ASSERT_TRUE(std::isfinite(r)) << "direction " << i;
    EXPECT_NEAR(r, 0.05, 0.005) << "direction " << i;
    sum += r;
    ++n;
  }
  const double up = zeroCrossing(esdf, centre, Eigen::Vector3d::UnitZ(), 0.09);
  EXPECT_NEAR(up, 0.05, 0.005);
  const double radius = (sum + up) / (n + 1);
  RecordProperty("radius_mm", std::to_string(radius * 1e3));
  std::printf("recovered radius %.2f mm (true 50 mm), held-out PSNR %.2f dB\n", radius * 1e3,
              double(report["held_out_psnr_db"]));
  EXPECT_NEAR(radius, 0.05, 0.003);
}

}  // namespace
}  // namespace ngpmpc::recon
