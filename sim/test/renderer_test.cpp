// The renderer and the scan writer: depth against analytic ray distances, poses against the
// pixels where points were rendered, occlusion in the bundled scene, and reproducibility.

#include <gtest/gtest.h>

#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "ngpmpc/common/transforms_json.h"
#include "ngpmpc/sim/renderer.h"
#include "ngpmpc/sim/scan_render.h"
#include "test_scenes.h"

namespace ngpmpc::sim {
namespace {

using Eigen::Vector3d;

std::filesystem::path tempDir(const std::string& name) {
  const auto dir = std::filesystem::temp_directory_path() / ("ngpmpc_render_" + name);
  std::filesystem::remove_all(dir);
  return dir;
}

class DepthOfTablePlane : public ::testing::TestWithParam<bool> {};

TEST_P(DepthOfTablePlane, EqualsTheAnalyticRayDistance) {
  const Scene scene = test::sceneWith("[]");
  RenderOptions options;
  options.samples_per_pixel = 1;
  const Renderer renderer(scene, options);
  CameraIntrinsics k = CameraIntrinsics::fromFov(160, 120, 70);
  if (GetParam()) {  // with lens distortion
    k.k1 = -0.12;
    k.k2 = 0.03;
    k.p1 = 0.001;
    k.p2 = -0.0005;
  }
  const Eigen::Isometry3d T = lookAt({0.2, -0.1, 0.45}, {0.6, 0.05, 0.0});
  const RenderedView view = renderer.render(k, T);
  int checked = 0;
  for (int v = 0; v < k.height; ++v)
    for (int u = 0; u < k.width; ++u) {
      if (view.object_id.at<int>(v, u) != -1) continue;
      const Vector3d d = T.linear() * k.ray({u + 0.5, v + 0.5});
      const double t = (scene.table.top_z - T.translation().z()) / d.z();
      const double z_depth = t * d.dot(T.linear().col(2));
      ASSERT_NEAR(view.depth_m.at<float>(v, u), z_depth, 1e-4) << u << ", " << v;
      ++checked;
    }
  EXPECT_GT(checked, k.width * k.height / 2);
}

INSTANTIATE_TEST_SUITE_P(Lens, DepthOfTablePlane, ::testing::Values(false, true));

TEST(ScanRender, PosesReprojectAKnownPointOntoWhereItWasRendered) {
  // A small bright green marker ball floating above an empty table, seen by wrist views.
  const Scene scene = test::sceneWith(
      R"([{"name": "marker", "shape": {"type": "sphere", "radius": 0.008}, "position": [0.52, 0.04, 0.042],
           "material": {"texture": "plain", "color": [0.0, 1.0, 0.0]}}])");
  const Vector3d X(0.52, 0.04, 0.05);
  ScanRenderOptions o;
  o.views = 12;
  o.camera = CameraIntrinsics::fromFov(320, 240, 65);
  o.camera.cx = 163.0;  // off-centre principal point, so that an axis mix-up shows
  o.camera.k1 = -0.05;
  o.render.samples_per_pixel = 16;
  // Flat lighting: the marker's image is then its silhouette, and no shading shifts its centre.
  o.render.light_intensity = 0.0;
  o.render.ambient = 1.0;
  const auto dir = tempDir("reproject");
  renderScan(scene, o, dir);
  const ScanDataset d = readTransformsJson(dir / "transforms.json");
  ASSERT_EQ(d.frames.size(), 12u);
  int checked = 0;
  for (const ScanFrame& f : d.frames) {
    const Vector3d p_cam = f.T_base_camera.inverse() * X;
    ASSERT_GT(p_cam.z(), 0);
    const Eigen::Vector2d expected = d.intrinsics.project(p_cam);
    if (expected.x() < 20 || expected.y() < 20 || expected.x() > 300 || expected.y() > 220)
      continue;
    const cv::Mat img = cv::imread((dir / f.file_path).string());  // BGR
    ASSERT_FALSE(img.empty());
    double su = 0, sv = 0, n = 0;
    for (int v = 0; v < img.rows; ++v)
      for (int u = 0; u < img.cols; ++u) {
        const cv::Vec3b c = img.at<cv::Vec3b>(v, u);
        // Pixels more than half covered by the marker (green well above red and blue).
        if (double(c[1]) - std::max(double(c[0]), double(c[2])) < 110) continue;
        su += u + 0.5;
        sv += v + 0.5;
        n += 1;
      }
    ASSERT_GT(n, 0) << f.file_path;
    EXPECT_NEAR(su / n, expected.x(), 0.5) << f.file_path;
    EXPECT_NEAR(sv / n, expected.y(), 0.5) << f.file_path;
    ++checked;
  }
  EXPECT_GE(checked, 4);
}

TEST(ScanRender, DepthPngsAreMillimetresOfTheRenderedDepth) {
  const Scene scene = loadScene(test::bundledScene(3));
  ScanRenderOptions o;
  o.views = 2;
  o.camera = CameraIntrinsics::fromFov(96, 72, 65);
  o.write_depth = true;
  o.render.samples_per_pixel = 1;
  const auto dir = tempDir("depth");
  renderScan(scene, o, dir);
  const ScanDataset d = readTransformsJson(dir / "transforms.json");
  const Renderer renderer(scene, o.render);
  for (const ScanFrame& f : d.frames) {
    ASSERT_FALSE(f.depth_file_path.empty());
    const cv::Mat mm = cv::imread((dir / f.depth_file_path).string(), cv::IMREAD_UNCHANGED);
    ASSERT_EQ(mm.type(), CV_16U);
    const RenderedView view = renderer.render(d.intrinsics, f.T_base_camera);
    for (int v = 0; v < mm.rows; ++v)
      for (int u = 0; u < mm.cols; ++u)
        ASSERT_NEAR(mm.at<uint16_t>(v, u) * d.integer_depth_scale, view.depth_m.at<float>(v, u),
                    6e-4);
  }
}

TEST(ScanRender, SameSeedSameFilesAndRealisticPoseErrors) {
  const Scene scene = loadScene(test::bundledScene(2));
  ScanRenderOptions o;
  o.views = 8;
  o.camera = CameraIntrinsics::fromFov(80, 60, 65);
  o.profile = ScanProfile::kRealistic;
  o.write_true_poses = true;
  o.seed = 42;
  const auto a = tempDir("seed_a"), b = tempDir("seed_b");
  const ScanRenderSummary sa = renderScan(scene, o, a);
  renderScan(scene, o, b);
  auto bytes = [](const std::filesystem::path& p) {
    std::ifstream in(p, std::ios::binary);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
  };
  EXPECT_EQ(bytes(a / "transforms.json"), bytes(b / "transforms.json"));
  EXPECT_EQ(bytes(a / "images/0003.jpg"), bytes(b / "images/0003.jpg"));
  // Errors of forward kinematics plus hand-eye calibration: about 2 mm and 0.2 degrees.
  EXPECT_GT(sa.mean_translation_error_m, 0.001);
  EXPECT_LT(sa.mean_translation_error_m, 0.004);
  EXPECT_GT(sa.mean_rotation_error_deg, 0.08);
  EXPECT_LT(sa.mean_rotation_error_deg, 0.4);
  const ScanDataset noisy = readTransformsJson(a / "transforms.json");
  const ScanDataset exact = readTransformsJson(a / "transforms_true.json");
  const double dt =
      (noisy.frames[0].T_base_camera.translation() - exact.frames[0].T_base_camera.translation())
          .norm();
  EXPECT_GT(dt, 1e-5);
  EXPECT_LT(dt, 0.01);
  // A different seed gives a different scan.
  o.seed = 43;
  const auto c = tempDir("seed_c");
  renderScan(scene, o, c);
  EXPECT_NE(bytes(a / "transforms.json"), bytes(c / "transforms.json"));
}

TEST(BundledScene1, TheSoupCanIsPartlyHiddenFromTheRobotSide) {
  const Scene full = loadScene(test::bundledScene(1));
  int can = -1;
  for (size_t i = 0; i < full.objects.size(); ++i)
    if (full.objects[i].name == "soup_can") can = int(i);
  ASSERT_GE(can, 0);
  Scene alone = full;
  alone.objects = {full.objects[size_t(can)]};
  RenderOptions o;
  o.samples_per_pixel = 1;
  o.shadows = false;
  const CameraIntrinsics k = CameraIntrinsics::fromFov(160, 120, 60);
  // A wrist camera above the front of the table, looking down across the cracker box at the can.
  const Eigen::Isometry3d T =
      lookAt({0.3, 0.0, 0.6}, full.objects[size_t(can)].T_base_object * Vector3d(0, 0, 0.05));
  auto pixels = [&](const Scene& s, int id) {
    const Renderer r(s, o);
    const RenderedView v = r.render(k, T);
    int count = 0;
    for (int y = 0; y < v.object_id.rows; ++y)
      for (int x = 0; x < v.object_id.cols; ++x) count += v.object_id.at<int>(y, x) == id;
    return count;
  };
  const int unoccluded = pixels(alone, 0), visible = pixels(full, can);
  ASSERT_GT(unoccluded, 50);
  const double share = double(visible) / unoccluded;
  EXPECT_GT(share, 0.02);
  EXPECT_LT(share, 0.9);
}

TEST(Renderer, ASpecularMaterialShowsAHighlightThatMovesWithTheViewpoint) {
  auto scene = [](double specular) {
    return test::sceneWith(R"([{"shape": {"type": "sphere", "radius": 0.05},
        "position": [0.5, 0, 0], "material": {"texture": "plain", "color": [0.4, 0.4, 0.4],
        "specular": )" + std::to_string(specular) +
                           "}}]");
  };
  RenderOptions o;
  o.samples_per_pixel = 1;
  const CameraIntrinsics k = CameraIntrinsics::fromFov(120, 90, 40);
  auto brightest = [&](const Scene& s, const Eigen::Isometry3d& T, cv::Point* where) {
    const RenderedView v = Renderer(s, o).render(k, T);
    cv::Mat grey;
    cv::extractChannel(v.rgb, grey, 1);
    double max = 0;
    cv::minMaxLoc(grey, nullptr, &max, nullptr, where, v.object_id == 0);  // the sphere only
    return max;
  };
  const Eigen::Isometry3d front = lookAt({0.2, -0.1, 0.3}, {0.5, 0, 0.05});
  const Eigen::Isometry3d side = lookAt({0.6, 0.3, 0.3}, {0.5, 0, 0.05});
  cv::Point a, b, c;
  const double matte = brightest(scene(0.0), front, &a);
  const double shiny = brightest(scene(0.8), front, &b);
  EXPECT_GT(shiny, matte + 0.3);
  // From elsewhere the highlight sits on another part of the sphere: it is not in the albedo.
  brightest(scene(0.8), side, &c);
  const Eigen::Vector3d towards_b = front.linear() * k.ray({b.x + 0.5, b.y + 0.5});
  const Eigen::Vector3d towards_c = side.linear() * k.ray({c.x + 0.5, c.y + 0.5});
  const RayHit hb = Renderer(scene(0.8), o).cast(front.translation(), towards_b);
  const RayHit hc = Renderer(scene(0.8), o).cast(side.translation(), towards_c);
  ASSERT_TRUE(hb.hit && hc.hit);
  EXPECT_GT((hb.point - hc.point).norm(), 0.005);
}

TEST(ScanRender, RejectsBadOptions) {
  const Scene scene = test::sceneWith("[]");
  ScanRenderOptions o;
  o.views = 0;
  EXPECT_THROW(renderScan(scene, o, tempDir("bad")), std::runtime_error);
  o.views = 1;
  o.trajectory = "spiral";
  EXPECT_THROW(renderScan(scene, o, tempDir("bad")), std::runtime_error);
  o.trajectory = "orbit";
  o.camera.fx = -1;
  EXPECT_THROW(renderScan(scene, o, tempDir("bad")), std::runtime_error);
}

}  // namespace
}  // namespace ngpmpc::sim
