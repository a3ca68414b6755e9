#pragma once
// What the CPU trainer learns per frame besides the field: a pose correction (an se(3) step,
// rotation vector then translation, right-multiplied in the camera frame) and an exposure (a
// log gain per colour channel on the rendered colour). Both live in one trainable buffer with
// one Adam state: the poses first (6 per frame), then the gains (3 per frame).
//
// Neither may move what the photometric loss cannot see: after each update the mean log gain
// of each channel is removed (the colour network holds the scan's average exposure), and so is
// the mean pose correction in the base frame (the scene stays where the given poses put it).

#include <Eigen/Geometry>
#include <cstdint>
#include <vector>

#include "ngpmpc/recon/ngp_model.h"

namespace ngpmpc::recon::cpu {

class FrameCorrections {
 public:
  explicit FrameCorrections(std::vector<Eigen::Isometry3d> given_poses);

  size_t frames() const { return given_.size(); }
  /// The three log gains of frame f.
  const float* logGains(size_t f) const { return &values_[6 * frames() + 3 * f]; }
  /// The six pose parameters of frame f (rotation vector, translation; camera frame).
  const float* poseCorrection(size_t f) const { return &values_[6 * f]; }
  /// Frame f's camera-to-base pose with its correction applied.
  const Eigen::Isometry3f& pose(size_t f) const { return poses_f_[f]; }
  const std::vector<Eigen::Isometry3f>& poses() const { return poses_f_; }

  /// Sums the rays' log-gain gradients (3 per ray) into their frames, takes one Adam step and
  /// removes the mean gain; returns the mean |log gain| over frames and channels.
  double updateExposure(const int* ray_frame, const double* ray_grad, int64_t rays,
                        const AdamConfig& adam, double lr, int64_t step);

  struct PoseStats {
    double mean_translation_m = 0, mean_rotation_deg = 0;
  };
  /// The same for the pose corrections (6 per ray), then refreshes pose().
  PoseStats updatePoses(const int* ray_frame, const double* ray_grad, int64_t rays,
                        const AdamConfig& adam, double lr, int64_t step);

 private:
  std::vector<Eigen::Isometry3d> given_;
  std::vector<float> values_;  ///< 6 per frame (poses), then 3 per frame (log gains)
  std::vector<float> grad_;
  DenseAdam adam_;
  std::vector<Eigen::Isometry3f> poses_f_;
};

}  // namespace ngpmpc::recon::cpu
