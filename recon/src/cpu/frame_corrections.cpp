#include "cpu/frame_corrections.h"

#include <algorithm>
#include <cmath>

#include "cpu/kernels.h"

namespace ngpmpc::recon::cpu {

FrameCorrections::FrameCorrections(std::vector<Eigen::Isometry3d> given_poses)
    : given_(std::move(given_poses)),
      values_(9 * given_.size(), 0.f),
      grad_(9 * given_.size(), 0.f),
      adam_(int64_t(9 * given_.size())) {
  for (const Eigen::Isometry3d& T : given_) poses_f_.push_back(T.cast<float>());
}

double FrameCorrections::updateExposure(const int* ray_frame, const double* ray_grad, int64_t rays,
                                        const AdamConfig& adam, double lr, int64_t step) {
  const size_t frames = given_.size(), offset = 6 * frames;
  float* gain = values_.data() + offset;
  float* grad = grad_.data() + offset;
  std::fill(grad, grad + 3 * frames, 0.f);
  for (int64_t r = 0; r < rays; ++r)
    for (int a = 0; a < 3; ++a)
      grad[3 * size_t(ray_frame[r]) + a] += float(ray_grad[3 * size_t(r) + a]);
  adam_.update(gain, grad, int64_t(3 * frames), adam, lr, step, int64_t(offset));
  // A gain common to all frames is the colour's own business: keep the mean log gain at zero,
  // so that a novel view rendered without a gain has the scan's average exposure.
  double sum_abs = 0;
  for (int a = 0; a < 3; ++a) {
    double mean = 0;
    for (size_t f = 0; f < frames; ++f) mean += gain[3 * f + a];
    mean /= double(frames);
    for (size_t f = 0; f < frames; ++f) {
      gain[3 * f + a] -= float(mean);
      sum_abs += std::abs(gain[3 * f + a]);
    }
  }
  return sum_abs / double(3 * frames);
}

FrameCorrections::PoseStats FrameCorrections::updatePoses(const int* ray_frame,
                                                          const double* ray_grad, int64_t rays,
                                                          const AdamConfig& adam, double lr,
                                                          int64_t step) {
  const size_t frames = given_.size();
  float* pose = values_.data();
  float* grad = grad_.data();
  std::fill(grad, grad + 6 * frames, 0.f);
  for (int64_t r = 0; r < rays; ++r)
    for (int a = 0; a < 6; ++a) grad[6 * ray_frame[r] + a] += float(ray_grad[6 * r + a]);
  adam_.update(pose, grad, int64_t(6 * frames), adam, lr, step, 0);
  // The photometric loss cannot see a motion of the whole scan and scene together: remove the
  // mean correction (in the base frame) so that the scene stays where the given poses put it.
  Eigen::Vector3d mean_w = Eigen::Vector3d::Zero(), mean_v = Eigen::Vector3d::Zero();
  for (size_t f = 0; f < frames; ++f) {
    const Eigen::Matrix3d R = given_[f].linear();
    mean_w += R * Eigen::Vector3f(&pose[6 * f]).cast<double>();
    mean_v += R * Eigen::Vector3f(&pose[6 * f + 3]).cast<double>();
  }
  mean_w /= double(frames);
  mean_v /= double(frames);
  double sum_t = 0, sum_r = 0;
  for (size_t f = 0; f < frames; ++f) {
    const Eigen::Isometry3d& T = given_[f];
    const Eigen::Vector3d w =
        Eigen::Vector3f(&pose[6 * f]).cast<double>() - T.linear().transpose() * mean_w;
    const Eigen::Vector3d v =
        Eigen::Vector3f(&pose[6 * f + 3]).cast<double>() - T.linear().transpose() * mean_v;
    for (int a = 0; a < 3; ++a) {
      pose[6 * f + a] = float(w[a]);
      pose[6 * f + 3 + a] = float(v[a]);
    }
    Eigen::Isometry3d C = Eigen::Isometry3d::Identity();
    C.linear() = expSo3(w);
    C.translation() = v;
    poses_f_[f] = (T * C).cast<float>();
    sum_t += v.norm();
    sum_r += w.norm();
  }
  return {sum_t / double(frames), sum_r / double(frames) * 180.0 / M_PI};
}

}  // namespace ngpmpc::recon::cpu
