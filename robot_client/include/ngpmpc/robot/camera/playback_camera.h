#pragma once
// Playback of a recorded scan: the frames of a `transforms.json` (or of a folder holding one) in
// their order, each with the camera pose the dataset gives. For handheld scans and for replaying
// a wrist scan without the arm.

#include <Eigen/Geometry>
#include <filesystem>
#include <string>

#include "ngpmpc/common/transforms_json.h"
#include "ngpmpc/robot/camera/camera_source.h"

namespace ngpmpc::robot {

class PlaybackCamera final : public CameraSource {
 public:
  /// `path`: a transforms.json, or a folder with one. Throws std::runtime_error naming the file
  /// and the field when it is unreadable.
  explicit PlaybackCamera(const std::filesystem::path& path);
  /// The next frame; false once every frame has been played.
  bool grab(CameraFrame* frame, int timeout_ms) override;
  int width() const override { return dataset_.intrinsics.width; }
  int height() const override { return dataset_.intrinsics.height; }
  const std::string& name() const override { return name_; }

  const ScanDataset& dataset() const { return dataset_; }
  /// Pose (camera to base, OpenCV axes) of the frame last grabbed.
  const Eigen::Isometry3d& pose() const { return pose_; }
  /// Encoded bytes of the frame last grabbed, as stored (no re-encoding on upload).
  const std::string& encoded() const { return encoded_; }
  bool encodedIsJpeg() const { return jpeg_; }
  size_t frameCount() const { return dataset_.frames.size(); }

 private:
  std::filesystem::path transforms_;
  ScanDataset dataset_;
  std::string name_;
  size_t next_ = 0;
  Eigen::Isometry3d pose_ = Eigen::Isometry3d::Identity();
  std::string encoded_;
  bool jpeg_ = false;
};

}  // namespace ngpmpc::robot
