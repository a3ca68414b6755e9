// The hard render profile: each of its effects switched on alone against a render with every
// effect off, and shown where it should be (docs/RENDER_PROFILES.md).

#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "ngpmpc/common/transforms_json.h"
#include "ngpmpc/sim/renderer.h"
#include "ngpmpc/sim/scan_render.h"
#include "test_scenes.h"

namespace ngpmpc::sim {
namespace {

using Eigen::Vector3d;

// A box on a plain, untextured table, no room: lighting effects stand out.
const char* kBox = R"([{"shape": {"type": "box", "size": [0.08, 0.08, 0.08]},
  "position": [0.5, 0, 0], "material": {"texture": "plain", "color": [0.5, 0.5, 0.5]}}])";

Scene plainScene() {
  Scene s = test::sceneWith(kBox);
  s.table.material = Material{TextureKind::kPlain, {0.6, 0.6, 0.6}, {0.6, 0.6, 0.6}, 1};
  return s;
}

HardProfileOptions allOff() {
  HardProfileOptions h;
  h.k1 = h.k2 = 0;
  h.vignetting = 0;
  h.light_radius_deg = 0;
  h.shadow_samples = 1;
  h.ao_samples = 0;
  h.specular_floor = 0;
  h.blur_subframes = 1;
  h.blur_translation_m = 0;
  h.blur_rotation_deg = 0;
  h.exposure_drift = h.white_balance_drift = 0;
  h.hand_eye_translation_m = h.hand_eye_rotation_deg = 0;
  h.encoder_offset_deg = 0;
  return h;
}

ScanRenderOptions hardScan(const HardProfileOptions& h) {
  ScanRenderOptions o;
  o.profile = ScanProfile::kHard;
  o.hard = h;
  o.views = 6;
  o.camera = CameraIntrinsics::fromFov(96, 72, 65);
  o.fk_translation_m = 0;
  o.fk_rotation_deg = 0;
  o.jpeg_quality = 100;
  return o;
}

std::vector<cv::Mat> renderImages(const Scene& scene, const ScanRenderOptions& o,
                                  const std::string& name, ScanRenderSummary* summary = nullptr) {
  const auto dir = std::filesystem::temp_directory_path() / ("ngpmpc_hard_" + name);
  std::filesystem::remove_all(dir);
  const ScanRenderSummary s = renderScan(scene, o, dir);
  if (summary) *summary = s;
  std::vector<cv::Mat> out;
  for (const ScanFrame& f : readTransformsJson(dir / "transforms.json").frames) {
    cv::Mat grey;
    cv::cvtColor(cv::imread((dir / f.file_path).string()), grey, cv::COLOR_BGR2GRAY);
    grey.convertTo(grey, CV_32F);
    out.push_back(grey);
  }
  return out;
}

// Table pixels whose brightness lies strictly between two levels.
int between(const RenderedView& v, float lo, float hi) {
  int n = 0;
  for (int y = 0; y < v.rgb.rows; ++y)
    for (int x = 0; x < v.rgb.cols; ++x) {
      const float g = v.rgb.at<cv::Vec3f>(y, x)[1];
      n += v.object_id.at<int>(y, x) == -1 && g > lo && g < hi;
    }
  return n;
}

TEST(HardProfile, AnAreaLightGivesShadowsAPenumbra) {
  const Scene scene = plainScene();
  const CameraIntrinsics k = CameraIntrinsics::fromFov(160, 120, 50);
  const Eigen::Isometry3d T = lookAt({0.5, -0.25, 0.45}, {0.5, 0, 0});
  RenderOptions o;
  o.samples_per_pixel = 1;
  const RenderedView sharp = Renderer(scene, o).render(k, T, 7);
  o.light_radius_deg = 6;
  o.shadow_samples = 32;
  const RenderedView soft = Renderer(scene, o).render(k, T, 7);
  // The table is 0.6 x (ambient + lit share x key): in shadow about 0.18, lit about 0.68.
  EXPECT_LT(between(sharp, 0.25f, 0.55f), 5);
  EXPECT_GT(between(soft, 0.25f, 0.55f), 40);
}

TEST(HardProfile, AmbientOcclusionDarkensTheTableBesideAnObject) {
  const Scene scene = plainScene();
  const CameraIntrinsics k = CameraIntrinsics::fromFov(160, 120, 50);
  RenderOptions o;
  o.samples_per_pixel = 1;
  o.shadows = false;
  const Renderer plain(scene, o);
  o.ao_samples = 64;
  const Renderer ao(scene, o);
  // The table point seen by the central pixel of a camera straight above it.
  auto at = [&](const Renderer& r, const Vector3d& p) {
    const Eigen::Isometry3d T = lookAt(p + Vector3d(0, 0, 0.3), p, Vector3d::UnitY());
    const RenderedView v = r.render(k, T, 3);
    EXPECT_EQ(v.object_id.at<int>(k.height / 2, k.width / 2), -1);
    return v.rgb.at<cv::Vec3f>(k.height / 2, k.width / 2)[1];
  };
  const Vector3d beside(0.5, 0.045, 0.0), far(0.5, 0.2, 0.0);
  EXPECT_LT(at(ao, beside), 0.97f * at(plain, beside));
  EXPECT_NEAR(at(ao, far), at(plain, far), 1e-4f);
}

TEST(HardProfile, TheSpecularFloorMakesMatteObjectsGlossy) {
  const Scene scene = test::sceneWith(R"([{"shape": {"type": "sphere", "radius": 0.05},
      "position": [0.5, 0, 0], "material": {"texture": "plain", "color": [0.4, 0.4, 0.4]}}])");
  const CameraIntrinsics k = CameraIntrinsics::fromFov(120, 90, 40);
  const Eigen::Isometry3d T = lookAt({0.2, -0.1, 0.3}, {0.5, 0, 0.05});
  RenderOptions o;
  o.samples_per_pixel = 1;
  auto brightest = [&](const RenderOptions& r) {
    const RenderedView v = Renderer(scene, r).render(k, T);
    cv::Mat g;
    cv::extractChannel(v.rgb, g, 1);
    double max = 0;
    cv::minMaxLoc(g, nullptr, &max, nullptr, nullptr, v.object_id == 0);
    return max;
  };
  const double matte = brightest(o);
  o.specular_floor = 0.5;
  EXPECT_GT(brightest(o), matte + 0.2);
}

TEST(HardProfile, LensDistortionIsWrittenForTheTrainer) {
  HardProfileOptions h = allOff();
  h.k1 = -0.1;
  h.k2 = 0.03;
  const auto dir = std::filesystem::temp_directory_path() / "ngpmpc_hard_distortion";
  std::filesystem::remove_all(dir);
  ScanRenderOptions o = hardScan(h);
  o.views = 1;
  renderScan(plainScene(), o, dir);
  const ScanDataset d = readTransformsJson(dir / "transforms.json");
  EXPECT_DOUBLE_EQ(d.intrinsics.k1, -0.1);
  EXPECT_DOUBLE_EQ(d.intrinsics.k2, 0.03);
  EXPECT_EQ(d.extra["profile"], "hard");
}

TEST(HardProfile, VignettingDarkensTheCorners) {
  const Scene scene = plainScene();
  HardProfileOptions h = allOff();
  const std::vector<cv::Mat> off = renderImages(scene, hardScan(h), "vig0");
  h.vignetting = 0.35;
  const std::vector<cv::Mat> on = renderImages(scene, hardScan(h), "vig1");
  double ratio_corner = 0, ratio_centre = 0;
  for (size_t i = 0; i < on.size(); ++i) {
    const cv::Rect corner(0, 0, 4, 3), centre(44, 33, 8, 6);
    ratio_corner += cv::mean(on[i](corner))[0] / std::max(1.0, cv::mean(off[i](corner))[0]);
    ratio_centre += cv::mean(on[i](centre))[0] / std::max(1.0, cv::mean(off[i](centre))[0]);
  }
  ratio_corner /= double(on.size());
  ratio_centre /= double(on.size());
  EXPECT_GT(ratio_centre, 0.95);
  EXPECT_LT(ratio_corner, 0.85);  // 1 - 0.35 r^2 in linear light, about 0.78 after sRGB
}

TEST(HardProfile, ExposureAndWhiteBalanceDriftBetweenFrames) {
  const Scene scene = plainScene();
  HardProfileOptions h = allOff();
  const std::vector<cv::Mat> off = renderImages(scene, hardScan(h), "ae0");
  h.exposure_drift = 0.06;
  const std::vector<cv::Mat> on = renderImages(scene, hardScan(h), "ae1");
  std::vector<double> log_ratio;
  for (size_t i = 0; i < on.size(); ++i)
    log_ratio.push_back(std::log(cv::mean(on[i])[0] / cv::mean(off[i])[0]));
  double spread = 0;
  for (double r : log_ratio) spread = std::max(spread, std::abs(r - log_ratio[0]));
  EXPECT_GT(spread, 0.02);  // the gain is not one constant
}

TEST(HardProfile, MotionBlurSoftensEdges) {
  Scene scene = plainScene();  // on a checkered table: edges everywhere
  scene.table.material = Material{TextureKind::kChecker, {0.8, 0.8, 0.8}, {0.1, 0.1, 0.1}, 1};
  HardProfileOptions h = allOff();
  h.blur_subframes = 4;
  const std::vector<cv::Mat> still = renderImages(scene, hardScan(h), "blur0");
  h.blur_translation_m = 0.03;  // several pixels of travel at this image size
  h.blur_rotation_deg = 5;
  const std::vector<cv::Mat> moving = renderImages(scene, hardScan(h), "blur1");
  auto energy = [](const std::vector<cv::Mat>& images) {
    double e = 0;
    for (const cv::Mat& g : images) {
      cv::Mat lap;
      cv::Laplacian(g, lap, CV_32F);
      e += cv::norm(lap, cv::NORM_L2SQR);
    }
    return e;
  };
  EXPECT_LT(energy(moving), 0.8 * energy(still));
}

TEST(HardProfile, EncoderOffsetsAndHandEyeErrorAreSystematic) {
  const Scene scene = plainScene();
  HardProfileOptions h = allOff();
  ScanRenderSummary none, joints, both;
  renderImages(scene, hardScan(h), "pose0", &none);
  EXPECT_LT(none.mean_translation_error_m, 2e-4);  // the IK's own tolerance, 0.1 mm
  h.encoder_offset_deg = 0.05;
  ScanRenderOptions o = hardScan(h);
  o.views = 12;
  renderImages(scene, o, "pose1", &joints);
  EXPECT_LT(joints.ik_failures, 12);
  // Offsets move the reported poses well beyond the IK's tolerance.
  EXPECT_GT(joints.mean_translation_error_m, 3 * none.mean_translation_error_m);
  h.hand_eye_translation_m = 0.003;
  h.hand_eye_rotation_deg = 0.3;
  o = hardScan(h);
  o.views = 12;
  renderImages(scene, o, "pose2", &both);
  EXPECT_GT(both.mean_translation_error_m, 0.002);
  EXPECT_LT(both.mean_translation_error_m, 0.01);
}

}  // namespace
}  // namespace ngpmpc::sim
