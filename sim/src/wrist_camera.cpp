#include "ngpmpc/sim/wrist_camera.h"

#include <opencv2/imgproc.hpp>

#include "ngpmpc/common/clock.h"
#include "ngpmpc/sim/scan_render.h"

namespace ngpmpc::sim {

SimulatedWristCamera::SimulatedWristCamera(const Scene& scene, const model::RobotModel& model,
                                           std::function<Eigen::VectorXd()> joint_positions,
                                           const WristCameraOptions& options)
    : model_(model), joint_positions_(std::move(joint_positions)), options_(options) {
  if (const std::string e = options.intrinsics.validate(); !e.empty())
    throw std::invalid_argument("wrist camera intrinsics: " + e);
  RenderOptions r;
  r.samples_per_pixel = options.samples_per_pixel;
  renderer_ = std::make_unique<Renderer>(scene, r);
  name_ = "sim:" + scene.name;
}

bool SimulatedWristCamera::grab(robot::CameraFrame* frame, int /*timeout_ms*/) {
  const Eigen::VectorXd q = joint_positions_();
  if (q.size() != model_.dof())
    throw std::runtime_error(name_ + ": " + std::to_string(q.size()) +
                             " joint positions for a robot of " + std::to_string(model_.dof()));
  last_pose_ = model_.tipPose(q) * options_.T_tcp_camera;
  const RenderedView view = renderer_->render(options_.intrinsics, last_pose_);
  const uint64_t seed = options_.seed * 7919u + sequence_;
  const cv::Mat bgr =
      linearToSrgb8(options_.sensor_effects ? sensorEffects(view.rgb, seed) : view.rgb);
  cv::cvtColor(bgr, frame->rgb, cv::COLOR_BGR2RGB);
  frame->timestamp_ns = monotonicNs();
  frame->sequence = sequence_++;
  return true;
}

}  // namespace ngpmpc::sim
