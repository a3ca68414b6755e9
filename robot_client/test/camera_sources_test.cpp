// The camera sources beside V4L2: playback of a recorded scan and the simulated wrist camera.

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <opencv2/imgproc.hpp>

#include "ngpmpc/robot/camera/playback_camera.h"
#include "ngpmpc/robot/scan_planner.h"
#include "ngpmpc/sim/scan_render.h"
#include "ngpmpc/sim/wrist_camera.h"

namespace fs = std::filesystem;
using namespace ngpmpc;

namespace {
const fs::path kDir = fs::temp_directory_path() / ("ngpmpc_cameras_" + std::to_string(getpid()));
const std::string kScene = std::string(NGPMPC_SOURCE_DIR) + "/sim/scenes/tabletop-1.json";
}  // namespace

TEST(PlaybackCamera, PlaysEveryFrameInOrderWithItsPoseThenEnds) {
  const sim::Scene scene = sim::loadScene(kScene);
  sim::ScanRenderOptions o;
  o.views = 3;
  o.camera = CameraIntrinsics::fromFov(64, 48, 65);
  o.render.samples_per_pixel = 1;
  sim::renderScan(scene, o, kDir / "scan");
  robot::PlaybackCamera camera(kDir / "scan");
  ASSERT_EQ(camera.frameCount(), 3u);
  EXPECT_EQ(camera.width(), 64);
  EXPECT_EQ(camera.height(), 48);
  const ScanDataset d = readTransformsJson(kDir / "scan" / "transforms.json");
  robot::CameraFrame f;
  for (size_t n = 0; n < 3; ++n) {
    ASSERT_TRUE(camera.grab(&f, 0));
    EXPECT_EQ(f.sequence, n);
    EXPECT_EQ(f.rgb.type(), CV_8UC3);
    EXPECT_EQ(f.rgb.cols, 64);
    EXPECT_TRUE(camera.pose().isApprox(d.frames[n].T_base_camera, 1e-12));
    std::ifstream in(kDir / "scan" / d.frames[n].file_path, std::ios::binary);
    EXPECT_TRUE(camera.encoded() == std::string(std::istreambuf_iterator<char>(in), {}));
  }
  EXPECT_FALSE(camera.grab(&f, 0));

  fs::remove(kDir / "scan" / d.frames[0].file_path);
  robot::PlaybackCamera broken(kDir / "scan" / "transforms.json");
  try {
    broken.grab(&f, 0);
    FAIL() << "a missing image played";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("frame 0: cannot read"), std::string::npos) << e.what();
  }
  EXPECT_THROW(robot::PlaybackCamera(kDir / "nothing_here"), std::runtime_error);
  fs::remove_all(kDir);
}

TEST(SimulatedWristCamera, RendersFromTheArmsPoseThroughItsMounting) {
  const sim::Scene scene = sim::loadScene(kScene);
  const model::RobotModel panda = model::RobotModel::panda();
  Eigen::VectorXd q(7);
  q << 0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785;
  sim::WristCameraOptions o;
  o.intrinsics = CameraIntrinsics::fromFov(160, 120, 70);
  o.T_tcp_camera = robot::ScanPlanOptions::defaultHandEye();
  o.sensor_effects = false;
  o.samples_per_pixel = 1;
  sim::SimulatedWristCamera camera(
      scene, panda, [&] { return q; }, o);
  robot::CameraFrame a, b;
  ASSERT_TRUE(camera.grab(&a, 0));
  EXPECT_EQ(a.rgb.type(), CV_8UC3);
  EXPECT_EQ(a.rgb.cols, 160);
  EXPECT_TRUE(camera.lastTruePose().isApprox(panda.tipPose(q) * o.T_tcp_camera, 1e-12));
  // The same pose rendered directly gives the same image (RGB order).
  sim::RenderOptions ro;
  ro.samples_per_pixel = 1;
  const sim::Renderer renderer(scene, ro);
  cv::Mat direct;
  cv::cvtColor(sim::linearToSrgb8(renderer.render(o.intrinsics, camera.lastTruePose()).rgb), direct,
               cv::COLOR_BGR2RGB);
  EXPECT_EQ(cv::norm(direct, a.rgb, cv::NORM_INF), 0.0);
  cv::Scalar mean, stddev;
  cv::meanStdDev(a.rgb, mean, stddev);
  EXPECT_GT(stddev[0], 5.0) << "a featureless view";
  // Another arm pose, another view.
  q[0] = 0.5;
  ASSERT_TRUE(camera.grab(&b, 0));
  EXPECT_EQ(b.sequence, 1u);
  EXPECT_GT(cv::norm(a.rgb, b.rgb, cv::NORM_L1) / double(a.rgb.total()), 5.0);
  // Wrong joint count is an error that names the camera.
  sim::SimulatedWristCamera bad(
      scene, panda, [] { return Eigen::VectorXd::Zero(3); }, o);
  EXPECT_THROW(bad.grab(&a, 0), std::runtime_error);
}
