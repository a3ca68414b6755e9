#pragma once
// Rendered views of a ChArUco board lying on the table, for hand-eye calibration in simulation:
// the board is a plane, so a view is its image warped by the plane's homography into the camera
// (exact for a plane), with slight blur and sensor noise.

#include <Eigen/Geometry>
#include <filesystem>
#include <opencv2/core.hpp>
#include <vector>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/robot/hand_eye.h"

namespace ngpmpc::sim {

struct BoardViewsOptions {
  robot::CharucoBoardSpec board;
  CameraIntrinsics intrinsics = CameraIntrinsics::fromFov(640, 480, 70);
  /// Where it lies: OpenCV's board frame (x along the rows, y down the printed page, z into the
  /// board), so a board face up on the table has its z axis pointing down.
  Eigen::Isometry3d T_base_board = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d T_tcp_camera_true = Eigen::Isometry3d::Identity();
  int views = 20;
  double noise_grey = 2.0;  ///< sensor noise, 8-bit grey levels (1 sigma)
  uint64_t seed = 1;
};

struct BoardView {
  Eigen::Isometry3d T_base_tcp;     ///< what forward kinematics reports
  Eigen::Isometry3d T_base_camera;  ///< the truth
  cv::Mat image;                    ///< 8-bit grey
};

/// Views from above the board at several distances, tilts and rolls, each showing the whole board.
std::vector<BoardView> renderBoardViews(const BoardViewsOptions& options);

/// Writes DIR/NNNN.png and DIR/views.json (intrinsics, board, one T_base_tcp per image).
void writeBoardViews(const std::filesystem::path& dir, const BoardViewsOptions& options,
                     const std::vector<BoardView>& views);

}  // namespace ngpmpc::sim
