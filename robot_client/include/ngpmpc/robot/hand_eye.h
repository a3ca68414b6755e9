#pragma once
// Hand-eye calibration of the wrist camera from views of a ChArUco board (OpenCV's aruco and
// calibrateHandEye), and the per-robot, per-camera configuration entry it produces.
//
// The board lies still (anywhere in reach); for each view the tool pose comes from forward
// kinematics and the board pose in the camera from its detected corners. The camera pose in the
// tool frame then follows from AX = XB; the residual is how far the board poses in the base frame
// that each view implies stray from their mean.

#include <Eigen/Geometry>
#include <filesystem>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/common/colmap_model.h"

namespace ngpmpc::robot {

struct CharucoBoardSpec {
  int squares_x = 7, squares_y = 5;
  double square_m = 0.04, marker_m = 0.03;
  int dictionary = 6;  ///< cv::aruco::DICT_5X5_250
  std::string validate() const;
};

struct HandEyeView {
  Eigen::Isometry3d T_base_tcp = Eigen::Isometry3d::Identity();  ///< forward kinematics
  cv::Mat image;                                                 ///< 8-bit grey or BGR
};

struct HandEyeResult {
  Eigen::Isometry3d T_tcp_camera = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d T_base_board = Eigen::Isometry3d::Identity();  ///< mean of the views
  int views_used = 0;
  std::vector<int> rejected;                 ///< views where the board was not found well enough
  double residual_mm = 0, residual_deg = 0;  ///< RMS spread of the implied board poses
  double max_residual_mm = 0, max_residual_deg = 0;
};

/// The board's pose in the camera (OpenCV axes) from one image (8-bit grey or BGR), or nullopt
/// when fewer than 8 of its corners are found.
std::optional<Eigen::Isometry3d> boardPoseInCamera(const cv::Mat& image,
                                                   const CameraIntrinsics& intrinsics,
                                                   const CharucoBoardSpec& board);

/// Puts `dataset` (COLMAP's poses, say: no metric scale, an arbitrary frame) into the board's
/// frame, or the robot base frame when `T_base_board` is where the board lies there. Each
/// ChArUco corner seen in 2 or more images is triangulated with the dataset's poses (the point
/// nearest its rays, through the camera's distortion), and the similarity that maps those onto
/// the board's own corners is applied to every pose. Residuals: the corners after it (mean,
/// max); `matched`: the images that show the board. Images are read from dir / file_path.
/// Throws when fewer than 4 corners are triangulated, saying in how many images it was found.
PoseAlignment alignToBoard(ScanDataset& dataset, const std::filesystem::path& dir,
                           const CharucoBoardSpec& board, const Eigen::Isometry3d& T_base_board);

/// Throws std::runtime_error when fewer than 3 views show the board (at least 8 corners each).
HandEyeResult calibrateHandEye(const std::vector<HandEyeView>& views,
                               const CameraIntrinsics& intrinsics, const CharucoBoardSpec& board);

/// The board as an image (white quiet zone of one square around it) and the homography from
/// board-frame metres (x, y, 0) to its pixels.
cv::Mat charucoBoardImage(const CharucoBoardSpec& board, int pixels_per_square,
                          cv::Matx33d* pixels_from_board);

/// The camera's configuration entry: `robot_client/robots/<robot>/cameras.yaml` holds one block per
/// camera with its hand-eye transform (translation in metres, quaternion x y z w).
Eigen::Isometry3d loadHandEye(const std::filesystem::path& cameras_yaml, const std::string& camera);
void saveHandEye(const std::filesystem::path& cameras_yaml, const std::string& robot,
                 const std::string& camera, const HandEyeResult& result);

}  // namespace ngpmpc::robot
