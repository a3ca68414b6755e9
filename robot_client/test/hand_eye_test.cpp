// Hand-eye calibration in simulation: rendered views of a ChArUco board on the table, the tool
// poses forward kinematics would report, and a camera mounted slightly off its nominal place.
// The calibration recovers the true mounting within 2 mm and 0.2 degrees.

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "ngpmpc/robot/hand_eye.h"
#include "ngpmpc/robot/scan_planner.h"
#include "ngpmpc/sim/board_views.h"
#include "ngpmpc/sim/renderer.h"
#include "ngpmpc/sim/scene.h"

namespace fs = std::filesystem;
using namespace ngpmpc;

namespace {

sim::BoardViewsOptions boardScene(int views) {
  sim::BoardViewsOptions o;
  o.views = views;
  o.T_base_board.translation() = Eigen::Vector3d(0.35, -0.14, 0.0005);
  // Face up: the board frame (x along the rows, y down the printed page) has its z into the table.
  o.T_base_board.rotate(Eigen::AngleAxisd(10 * M_PI / 180, Eigen::Vector3d::UnitZ()));
  o.T_base_board.rotate(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()));
  // The true mounting: the nominal one off by (2.5, -1.5, 2) mm and 0.4 degrees.
  o.T_tcp_camera_true = robot::ScanPlanOptions::defaultHandEye();
  o.T_tcp_camera_true.translation() += Eigen::Vector3d(0.0025, -0.0015, 0.002);
  o.T_tcp_camera_true.rotate(
      Eigen::AngleAxisd(0.4 * M_PI / 180, Eigen::Vector3d(1, 2, -1).normalized()));
  return o;
}

}  // namespace

TEST(HandEye, RecoversTheTrueMountingFromRenderedBoardViews) {
  const sim::BoardViewsOptions o = boardScene(20);
  const std::vector<sim::BoardView> rendered = sim::renderBoardViews(o);
  std::vector<robot::HandEyeView> views;
  for (const auto& v : rendered) views.push_back({v.T_base_tcp, v.image});
  const robot::HandEyeResult r = robot::calibrateHandEye(views, o.intrinsics, o.board);
  const double error_mm =
      1000 * (r.T_tcp_camera.translation() - o.T_tcp_camera_true.translation()).norm();
  const double error_deg =
      Eigen::AngleAxisd(r.T_tcp_camera.linear().transpose() * o.T_tcp_camera_true.linear())
          .angle() *
      180 / M_PI;
  std::printf("hand-eye: %d views used, error %.3f mm / %.4f deg, residual %.3f mm / %.4f deg\n",
              r.views_used, error_mm, error_deg, r.residual_mm, r.residual_deg);
  EXPECT_GE(r.views_used, 15);
  EXPECT_LT(error_mm, 2.0);
  EXPECT_LT(error_deg, 0.2);
  EXPECT_LT(r.residual_mm, 2.0);
  EXPECT_LT(1000 * (r.T_base_board.translation() - o.T_base_board.translation()).norm(), 3.0);
  // The nominal mounting is measurably off: the calibration changed something.
  EXPECT_GT(
      1000 * (robot::ScanPlanOptions::defaultHandEye().translation() - r.T_tcp_camera.translation())
                 .norm(),
      2.0);
}

TEST(HandEye, TooFewBoardViewsIsAnError) {
  const sim::BoardViewsOptions o = boardScene(2);
  std::vector<robot::HandEyeView> views;
  for (const auto& v : sim::renderBoardViews(o)) views.push_back({v.T_base_tcp, v.image});
  views.push_back({Eigen::Isometry3d::Identity(), cv::Mat(480, 640, CV_8UC1, cv::Scalar(90))});
  try {
    robot::calibrateHandEye(views, o.intrinsics, o.board);
    FAIL() << "calibrated from 2 views";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("found in 2 of 3 views; at least 3"), std::string::npos)
        << e.what();
  }
}

TEST(HandEye, ConfigEntryRoundTripAndErrors) {
  const fs::path dir = fs::temp_directory_path() / ("ngpmpc_hand_eye_" + std::to_string(getpid()));
  fs::create_directories(dir);
  robot::HandEyeResult r;
  r.T_tcp_camera.translation() = Eigen::Vector3d(0.051, -0.002, -0.049);
  r.T_tcp_camera.rotate(Eigen::AngleAxisd(0.01, Eigen::Vector3d::UnitY()));
  r.views_used = 12;
  robot::saveHandEye(dir / "cameras.yaml", "panda", "wrist", r);
  const Eigen::Isometry3d back = robot::loadHandEye(dir / "cameras.yaml", "wrist");
  EXPECT_LT((back.matrix() - r.T_tcp_camera.matrix()).cwiseAbs().maxCoeff(), 1e-12);
  // The bundled entry loads and is the nominal mounting.
  const Eigen::Isometry3d nominal = robot::loadHandEye(
      std::string(NGPMPC_SOURCE_DIR) + "/model/robots/panda/cameras.yaml", "wrist");
  EXPECT_LT(
      (nominal.matrix() - robot::ScanPlanOptions::defaultHandEye().matrix()).cwiseAbs().maxCoeff(),
      1e-12);
  try {
    robot::loadHandEye(dir / "cameras.yaml", "side");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("no camera 'side'"), std::string::npos);
  }
  std::ofstream(dir / "bad.yaml") << "cameras:\n  wrist:\n    T_tcp_camera:\n      "
                                     "translation_m: [0, 0]\n";
  try {
    robot::loadHandEye(dir / "bad.yaml", "wrist");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("translation_m (3) and quaternion_xyzw (4)"),
              std::string::npos);
  }
  fs::remove_all(dir);
}

// Poses in no metric frame (COLMAP's: a tenth of the scale, turned and moved) come back in the
// robot base frame from the board the images show: camera centres within 2 mm of the truth.
TEST(BoardFrame, PutsUnscaledPosesInTheBaseFrame) {
  const sim::BoardViewsOptions o = boardScene(12);
  const std::vector<sim::BoardView> rendered = sim::renderBoardViews(o);
  const fs::path dir = fs::temp_directory_path() / "ngpmpc_board_frame";
  fs::remove_all(dir);
  fs::create_directories(dir);
  Eigen::Isometry3d arbitrary = Eigen::Isometry3d::Identity();
  arbitrary.rotate(Eigen::AngleAxisd(1.1, Eigen::Vector3d(0.3, -1, 0.5).normalized()));
  arbitrary.translation() = Eigen::Vector3d(2, -1, 0.4);
  const double scale = 0.1;
  ScanDataset d;
  d.intrinsics = o.intrinsics;
  for (size_t v = 0; v < rendered.size(); ++v) {
    const std::string name = "view" + std::to_string(v) + ".png";
    cv::imwrite((dir / name).string(), rendered[v].image);
    ScanFrame f;
    f.file_path = name;
    f.T_base_camera = arbitrary * rendered[v].T_base_camera;
    f.T_base_camera.translation() = scale * (arbitrary * rendered[v].T_base_camera.translation());
    d.frames.push_back(f);
  }
  const PoseAlignment a = robot::alignToBoard(d, dir, o.board, o.T_base_board);
  EXPECT_EQ(a.matched, 12);
  EXPECT_NEAR(a.scale, 1 / scale, 0.02 / scale);
  double worst = 0;
  for (size_t v = 0; v < rendered.size(); ++v)
    worst = std::max(
        worst,
        (d.frames[v].T_base_camera.translation() - rendered[v].T_base_camera.translation()).norm());
  std::printf("board frame: worst camera centre %.3f mm, residual mean %.3f mm\n", 1e3 * worst,
              1e3 * a.mean_position_m);
  EXPECT_LT(worst, 0.002);
  EXPECT_LT(a.mean_rotation_deg, 0.2);
  // No board in the images: an error that says how many showed it.
  for (size_t v = 0; v < rendered.size(); ++v)
    cv::imwrite((dir / d.frames[v].file_path).string(),
                cv::Mat(rendered[v].image.size(), CV_8UC1, cv::Scalar(128)));
  try {
    robot::alignToBoard(d, dir, o.board, o.T_base_board);
    FAIL() << "aligned without a board";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("found in 0 of 12 images"), std::string::npos);
  }
}

// The renderer's `charuco` texture prints the board where the scene says: a view of a board
// object on the table, detected by OpenCV, gives back the board pose the texture's frame
// defines (its corner at (-W/2, +H/2) on the top face, x along local x, z into the table).
TEST(BoardFrame, TheRenderedCharucoTextureIsDetectedWhereItLies) {
  const sim::Scene scene = sim::parseScene(
      R"({"format": "ngpmpc-scene/1", "name": "board",
      "table": {"top_z": 0.0, "center": [0.5, 0.0], "size": [1.2, 0.9], "thickness": 0.04},
      "workspace": {"min": [0.125, -0.30, 0.0], "max": [0.875, 0.30, 0.225]},
      "objects": [{"name": "board", "shape": {"type": "box", "size": [0.21, 0.18, 0.002]},
        "position": [0.4, 0.05, 0.0], "rpy_deg": [0, 0, 20],
        "material": {"texture": "charuco", "board": {"squares": [5, 4], "square": 0.03,
                                                      "marker": 0.022}}}],
      "environment": {"walls": false}})",
      ".");
  sim::RenderOptions ro;
  ro.samples_per_pixel = 4;
  const sim::Renderer renderer(scene, ro);
  const CameraIntrinsics k = CameraIntrinsics::fromFov(640, 480, 60);
  const Eigen::Isometry3d T_base_cam = lookAt({0.25, -0.15, 0.35}, {0.4, 0.05, 0.0});
  const sim::RenderedView view = renderer.render(k, T_base_cam);
  cv::Mat grey;
  cv::cvtColor(view.rgb, grey, cv::COLOR_RGB2GRAY);
  grey.convertTo(grey, CV_8U, 255.0);
  robot::CharucoBoardSpec spec;
  spec.squares_x = 5;
  spec.squares_y = 4;
  spec.square_m = 0.03;
  spec.marker_m = 0.022;
  const std::optional<Eigen::Isometry3d> T_cam_board = robot::boardPoseInCamera(grey, k, spec);
  ASSERT_TRUE(T_cam_board.has_value());
  Eigen::Isometry3d T_base_obj = Eigen::Isometry3d::Identity();
  T_base_obj.translation() = Eigen::Vector3d(0.4, 0.05, 0.0);
  T_base_obj.rotate(Eigen::AngleAxisd(20 * M_PI / 180, Eigen::Vector3d::UnitZ()));
  Eigen::Isometry3d T_obj_board = Eigen::Isometry3d::Identity();
  T_obj_board.translation() = Eigen::Vector3d(-0.075, 0.06, 0.002);
  T_obj_board.linear() = Eigen::Vector3d(1, -1, -1).asDiagonal();
  const Eigen::Isometry3d truth = T_base_obj * T_obj_board, found = T_base_cam * *T_cam_board;
  const double mm = 1e3 * (found.translation() - truth.translation()).norm();
  const double deg =
      Eigen::AngleAxisd(found.linear().transpose() * truth.linear()).angle() * 180 / M_PI;
  std::printf("rendered board found %.2f mm / %.3f deg from where it lies\n", mm, deg);
  EXPECT_LT(mm, 2.0);
  EXPECT_LT(deg, 1.0);
}
