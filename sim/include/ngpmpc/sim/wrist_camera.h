#pragma once
// The simulated wrist camera: renders the scene from where the arm's camera is, that is the
// forward kinematics of the joint positions it is given times the camera's true mounting, with
// the realistic profile's sensor effects. Its true mounting may differ from the hand-eye
// transform the robot is configured with (a calibration error), as a real camera's does.

#include <Eigen/Geometry>
#include <functional>
#include <memory>
#include <string>

#include "ngpmpc/model/robot_model.h"
#include "ngpmpc/robot/camera/camera_source.h"
#include "ngpmpc/sim/renderer.h"
#include "ngpmpc/sim/scene.h"

namespace ngpmpc::sim {

struct WristCameraOptions {
  CameraIntrinsics intrinsics = CameraIntrinsics::fromFov(640, 480, 70);
  Eigen::Isometry3d T_tcp_camera = Eigen::Isometry3d::Identity();  ///< the true mounting
  bool sensor_effects = true;  ///< noise, blur and exposure wander of the realistic profile
  int samples_per_pixel = 4;
  uint64_t seed = 1;
};

class SimulatedWristCamera final : public robot::CameraSource {
 public:
  /// `joint_positions` tells where the arm is when a frame is grabbed.
  SimulatedWristCamera(const Scene& scene, const model::RobotModel& model,
                       std::function<Eigen::VectorXd()> joint_positions,
                       const WristCameraOptions& options);
  bool grab(robot::CameraFrame* frame, int timeout_ms) override;
  int width() const override { return options_.intrinsics.width; }
  int height() const override { return options_.intrinsics.height; }
  const std::string& name() const override { return name_; }
  /// Where the camera truly was for the last frame (for checks; a robot never knows it).
  const Eigen::Isometry3d& lastTruePose() const { return last_pose_; }

 private:
  const model::RobotModel& model_;
  std::function<Eigen::VectorXd()> joint_positions_;
  WristCameraOptions options_;
  std::unique_ptr<Renderer> renderer_;
  std::string name_;
  uint64_t sequence_ = 0;
  Eigen::Isometry3d last_pose_ = Eigen::Isometry3d::Identity();
};

}  // namespace ngpmpc::sim
