#include "ngpmpc/sim/scan_render.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>
#include <stdexcept>

#include "ngpmpc/common/progress.h"
#include "ngpmpc/common/transforms_json.h"
#include "ngpmpc/model/ik.h"
#include "ngpmpc/robot/scan_planner.h"
#include "ngpmpc/sim/trajectory.h"

namespace ngpmpc::sim {
namespace {

Eigen::Matrix3d smallRotation(const Eigen::Vector3d& rotvec) {
  const double angle = rotvec.norm();
  if (angle < 1e-15) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(angle, rotvec / angle).toRotationMatrix();
}

Eigen::Vector3d randomUnit(std::mt19937_64& rng) {
  std::normal_distribution<double> n01;
  Eigen::Vector3d v(n01(rng), n01(rng), n01(rng));
  return v.normalized();
}

std::string frameName(int n, const char* ext) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%04d.%s", n, ext);
  return buf;
}

// Scales a relative pose's rotation and translation by `f` (a first-order screw).
Eigen::Isometry3d scaledMotion(const Eigen::Isometry3d& delta, double f) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  const Eigen::AngleAxisd aa(delta.linear());
  T.linear() = Eigen::AngleAxisd(f * aa.angle(), aa.axis()).toRotationMatrix();
  T.translation() = f * delta.translation();
  return T;
}

// Brightness falloff towards the image corners: 1 - v * r^2 (r = 1 at a corner), a common
// model of a small lens's vignetting (cos^4 law to second order).
void vignette(cv::Mat* rgb, double v) {
  const double cx = 0.5 * rgb->cols, cy = 0.5 * rgb->rows, r2max = cx * cx + cy * cy;
  for (int y = 0; y < rgb->rows; ++y) {
    auto* p = rgb->ptr<cv::Vec3f>(y);
    for (int x = 0; x < rgb->cols; ++x) {
      const double dx = x + 0.5 - cx, dy = y + 0.5 - cy;
      p[x] *= float(1 - v * (dx * dx + dy * dy) / r2max);
    }
  }
}

}  // namespace

cv::Mat sensorEffects(const cv::Mat& rgb_linear, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n01;
  std::uniform_real_distribution<double> u01;
  const double gain = std::exp(0.08 * n01(rng));  // auto-exposure wander
  const double blur_sigma_px = 0.4 + 0.5 * u01(rng);
  cv::Mat img;
  cv::GaussianBlur(rgb_linear, img, cv::Size(0, 0), blur_sigma_px);
  img *= gain;
  // Shot noise (variance proportional to signal) plus read noise, per channel.
  constexpr double kShot = 1.0 / 2500.0, kRead = 0.004;
  for (int v = 0; v < img.rows; ++v) {
    std::mt19937_64 row_rng(seed * 1000003u + uint64_t(v));
    std::normal_distribution<float> noise;
    auto* p = img.ptr<cv::Vec3f>(v);
    for (int u = 0; u < img.cols; ++u)
      for (int c = 0; c < 3; ++c) {
        const float x = std::max(0.f, p[u][c]);
        p[u][c] = x + float(std::sqrt(kShot * x + kRead * kRead)) * noise(row_rng);
      }
  }
  return img;
}

cv::Mat linearToSrgb8(const cv::Mat& rgb) {
  cv::Mat out(rgb.rows, rgb.cols, CV_8UC3);
  for (int v = 0; v < rgb.rows; ++v) {
    const auto* in = rgb.ptr<cv::Vec3f>(v);
    auto* o = out.ptr<cv::Vec3b>(v);
    for (int u = 0; u < rgb.cols; ++u)
      for (int c = 0; c < 3; ++c) {
        const double x = std::clamp(double(in[u][c]), 0.0, 1.0);
        const double s = x <= 0.0031308 ? 12.92 * x : 1.055 * std::pow(x, 1 / 2.4) - 0.055;
        o[u][2 - c] = uint8_t(std::lround(255.0 * s));  // RGB -> BGR
      }
  }
  return out;
}

ScanRenderSummary renderScan(const Scene& scene, const ScanRenderOptions& o,
                             const std::filesystem::path& out_dir, Progress* progress) {
  if (const std::string err = o.camera.validate(); !err.empty())
    throw std::runtime_error("camera: " + err);
  if (o.views < 1 || o.views > 10000)
    throw std::runtime_error("views must be in [1, 10000] (got " + std::to_string(o.views) + ")");
  if (o.trajectory != "wrist" && o.trajectory != "orbit")
    throw std::runtime_error("trajectory must be \"wrist\" or \"orbit\" (got \"" + o.trajectory +
                             "\")");
  std::filesystem::create_directories(out_dir / "images");
  if (o.write_depth) std::filesystem::create_directories(out_dir / "depth");

  std::vector<Eigen::Isometry3d> poses;
  if (o.trajectory == "wrist") {
    WristTrajectoryOptions w;
    w.views = o.views;
    w.seed = o.seed;
    poses = wristTrajectory(scene, w);
  } else {
    poses = orbitTrajectory(scene, o.views, 0.6, 45.0);
  }

  const bool hard = o.profile == ScanProfile::kHard;
  const bool realistic = o.profile == ScanProfile::kRealistic || hard;
  const HardProfileOptions& h = o.hard;
  std::mt19937_64 pose_rng(o.seed ^ 0x5EEDF00Dull);
  std::normal_distribution<double> n01;
  // Hand-eye calibration error: one rigid offset in the camera frame for the whole scan.
  Eigen::Isometry3d hand_eye_error = Eigen::Isometry3d::Identity();
  if (realistic) {
    hand_eye_error.linear() =
        smallRotation(randomUnit(pose_rng) *
                      (hard ? h.hand_eye_rotation_deg : o.hand_eye_rotation_deg) * M_PI / 180);
    hand_eye_error.translation() =
        randomUnit(pose_rng) * (hard ? h.hand_eye_translation_m : o.hand_eye_translation_m);
  }

  CameraIntrinsics camera = o.camera;
  RenderOptions render = o.render;
  const model::RobotModel arm = hard ? model::RobotModel::panda() : model::RobotModel();
  Eigen::VectorXd encoder_offsets;
  const Eigen::Isometry3d T_tcp_camera = robot::ScanPlanOptions::defaultHandEye();
  if (hard) {
    if (!camera.hasDistortion()) {
      camera.k1 = h.k1;
      camera.k2 = h.k2;
    }
    render.light_radius_deg = h.light_radius_deg;
    render.shadow_samples = h.shadow_samples;
    render.ao_samples = h.ao_samples;
    render.ao_distance_m = h.ao_distance_m;
    render.specular_floor = h.specular_floor;
    render.samples_per_pixel = 1;  // the sub-frames sample each pixel, jittered
    encoder_offsets = Eigen::VectorXd(arm.dof());
    for (int j = 0; j < arm.dof(); ++j)
      encoder_offsets[j] = n01(pose_rng) * h.encoder_offset_deg * M_PI / 180;
  }

  const Renderer renderer(scene, render);
  ScanDataset written, truth;
  written.intrinsics = truth.intrinsics = camera;
  nlohmann::json extra = {
      {"scene", scene.name},
      {"units", "metres"},
      {"frame", "robot base"},
      {"profile", hard        ? "hard"
                  : realistic ? "realistic"
                              : "clean"},
      {"trajectory", o.trajectory},
      {"seed", o.seed},
      {"workspace",
       {{"min", {scene.workspace_min.x(), scene.workspace_min.y(), scene.workspace_min.z()}},
        {"max", {scene.workspace_max.x(), scene.workspace_max.y(), scene.workspace_max.z()}}}}};
  written.extra = extra;
  written.extra["poses"] =
      hard        ? "forward kinematics with encoder offsets + hand-eye (with their errors)"
      : realistic ? "forward kinematics + hand-eye (with their errors)"
                  : "exact";
  truth.extra = extra;
  truth.extra["poses"] = "exact";

  ScanRenderSummary summary;
  const auto start = std::chrono::steady_clock::now();
  const int spp = hard ? h.blur_subframes : std::max(1, render.samples_per_pixel);
  std::mt19937_64 drift_rng(o.seed ^ 0xD41F7ull);
  double log_gain = 0;
  Eigen::Vector3d log_wb = Eigen::Vector3d::Zero();
  Eigen::VectorXd q_prev =
      hard ? arm.clampToLimits(Eigen::VectorXd::Zero(arm.dof())) : Eigen::VectorXd();
  for (size_t n = 0; n < poses.size(); ++n) {
    const Eigen::Isometry3d& T_true = poses[n];
    RenderedView view;
    if (!hard) {
      view = renderer.render(camera, T_true);
    } else {
      // Motion blur: the camera moves towards the next view during the exposure; the written
      // pose is the exposure's middle. Each sub-frame is shifted by a quarter pixel (2 x 2).
      const Eigen::Isometry3d delta =
          T_true.inverse() * poses[n + 1 < poses.size() ? n + 1 : n - (n > 0)];
      const double travel = delta.translation().norm(),
                   turn = Eigen::AngleAxisd(delta.linear()).angle();
      double f = 0;
      if (travel > 1e-9) f = h.blur_translation_m / travel;
      if (turn > 1e-9) f = std::min(f, h.blur_rotation_deg * M_PI / 180 / turn);
      cv::Mat sum;
      const int k_total = std::max(1, h.blur_subframes);
      for (int k = 0; k < k_total; ++k) {
        const double tau = (k + 0.5) / k_total - 0.5;
        CameraIntrinsics jittered = camera;
        jittered.cx += 0.25 * ((k & 1) ? 1 : -1);
        jittered.cy += 0.25 * ((k & 2) ? 1 : -1);
        RenderedView sub = renderer.render(jittered, T_true * scaledMotion(delta, tau * f),
                                           uint32_t(o.seed * 131u + n * 16u + uint32_t(k)));
        if (k == 0) {
          view = sub;
          sum = sub.rgb.clone();
        } else {
          sum += sub.rgb;
        }
      }
      view.rgb = sum / double(k_total);
      if (o.write_depth) view.depth_m = renderer.render(camera, T_true).depth_m;  // at the pose
      vignette(&view.rgb, h.vignetting);
      // Auto-exposure and white balance wander from frame to frame (AR(1), 0.9).
      log_gain = 0.9 * log_gain + h.exposure_drift * n01(drift_rng);
      for (int c = 0; c < 3; ++c)
        log_wb[c] = 0.9 * log_wb[c] + h.white_balance_drift * n01(drift_rng);
      const cv::Scalar gains(std::exp(log_gain + log_wb[0]), std::exp(log_gain + log_wb[1]),
                             std::exp(log_gain + log_wb[2]));
      cv::multiply(view.rgb, gains, view.rgb);
    }
    ScanFrame frame;
    frame.file_path = "images/" + frameName(int(n), realistic ? "jpg" : "png");
    if (realistic) {
      const cv::Mat img = linearToSrgb8(sensorEffects(view.rgb, o.seed * 7919u + n));
      if (!cv::imwrite((out_dir / frame.file_path).string(), img,
                       {cv::IMWRITE_JPEG_QUALITY, o.jpeg_quality}))
        throw std::runtime_error((out_dir / frame.file_path).string() + ": cannot write image");
    } else if (!cv::imwrite((out_dir / frame.file_path).string(), linearToSrgb8(view.rgb))) {
      throw std::runtime_error((out_dir / frame.file_path).string() + ": cannot write image");
    }
    if (o.write_depth) {
      frame.depth_file_path = "depth/" + frameName(int(n), "png");
      cv::Mat depth_mm;
      view.depth_m.convertTo(depth_mm, CV_16U, 1000.0);  // rounds and saturates at 65.535 m
      if (!cv::imwrite((out_dir / frame.depth_file_path).string(), depth_mm))
        throw std::runtime_error((out_dir / frame.depth_file_path).string() + ": cannot write");
    }
    ScanFrame true_frame = frame;
    true_frame.T_base_camera = T_true;
    frame.T_base_camera = T_true;
    if (hard) {
      // The arm's joints where the camera truly was, read with constant encoder offsets, then
      // forward kinematics and the configured (not the true) mounting, as a robot reports it.
      const Eigen::Isometry3d T_true_mount = T_tcp_camera * hand_eye_error;
      const Eigen::Isometry3d T_base_tcp = T_true * T_true_mount.inverse();
      model::IkOptions ik;
      ik.seed = o.seed + n;
      ik.restarts = 48;
      const std::optional<Eigen::VectorXd> q = model::solveIk(arm, T_base_tcp, q_prev, ik);
      if (q) {
        q_prev = *q;
        frame.T_base_camera = arm.tipPose(*q + encoder_offsets) * T_tcp_camera;
      } else {
        ++summary.ik_failures;
        frame.T_base_camera = T_base_tcp * T_tcp_camera;
      }
    }
    if (realistic) {
      // Forward-kinematics error: a small base-frame perturbation of each frame's pose.
      Eigen::Isometry3d fk_error = Eigen::Isometry3d::Identity();
      fk_error.linear() =
          smallRotation(Eigen::Vector3d(n01(pose_rng), n01(pose_rng), n01(pose_rng)) *
                        o.fk_rotation_deg * M_PI / 180);
      fk_error.translation() =
          Eigen::Vector3d(n01(pose_rng), n01(pose_rng), n01(pose_rng)) * o.fk_translation_m;
      Eigen::Isometry3d T_noisy = hard ? frame.T_base_camera : T_true * hand_eye_error;
      T_noisy.linear() = fk_error.linear() * T_noisy.linear();
      T_noisy.translation() += fk_error.translation();
      frame.T_base_camera = T_noisy;
    }
    const Eigen::Isometry3d delta = T_true.inverse() * frame.T_base_camera;
    summary.mean_translation_error_m += delta.translation().norm() / double(poses.size());
    summary.mean_rotation_error_deg +=
        Eigen::AngleAxisd(delta.linear()).angle() * 180 / M_PI / double(poses.size());
    written.frames.push_back(frame);
    truth.frames.push_back(true_frame);
    if (progress) progress->advance();
  }
  writeTransformsJson(out_dir / "transforms.json", written);
  if (o.write_true_poses) writeTransformsJson(out_dir / "transforms_true.json", truth);
  summary.frames = int(poses.size());
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const double rays = double(poses.size()) * camera.width * camera.height * (spp > 1 ? spp + 1 : 1);
  summary.rays_per_second = rays / std::max(1e-9, summary.seconds);
  return summary;
}

}  // namespace ngpmpc::sim
