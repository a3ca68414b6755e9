#pragma once
// Scan viewpoints for the wrist camera: candidate camera poses on a cap above the workspace
// (rings of elevation and azimuth at two distances, each looking at the workspace's lower
// centre, one ring looking at the border from above, and views of the upper corners from the
// inside), kept when inverse kinematics reaches
// them with every robot sphere clear of a conservative prior (everything below the table top, and
// the whole workspace box, counted as occupied: the scene is not known yet), ordered into a short
// tour in joint space. Coverage is the share of workspace cells that at least `min_views_per_cell`
// views see (inside the image, within the depth range; occlusion is unknown before the scan).

#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/model/robot_model.h"

namespace ngpmpc::robot {

struct ScanPlanOptions {
  /// Camera pose in the tool frame (OpenCV camera axes): the hand-eye transform.
  Eigen::Isometry3d T_tcp_camera = defaultHandEye();
  CameraIntrinsics intrinsics = CameraIntrinsics::fromFov(640, 480, 70);
  int azimuths = 16;  ///< per elevation ring
  std::vector<double> elevations_deg = {35, 50, 65, 80};
  std::vector<double> distances_m = {0.40, 0.55};     ///< camera to its look-at point
  std::vector<double> rolls_deg = {0, 30, -30, 180};  ///< about the optical axis, tried in turn
  /// One more ring of views, each looking at a point edge_share of the way from the centre to
  /// the workspace's border on its own side, from above it.
  int edge_views = 16;
  double edge_share = 0.7;
  double edge_elevation_deg = 60;
  double edge_distance_m = 0.40;
  /// Views of the workspace's four upper corners from its inside (looking outwards and down at
  /// each corner, one per elevation): the arm's own side of the table and the far corners are
  /// out of every view of the rings above, and space no camera saw counts as occupied.
  std::vector<double> corner_elevations_deg = {30, 45};
  double corner_distance_m = 0.40;
  /// Views of the workspace's side nearest the robot's base, from the inside (looking back
  /// towards the base and down at points spread along that side, low over the table): the rings
  /// above see that strip only sideways and at grazing angles, and the arm reaches goals there.
  int near_side_views = 5;  ///< points along the side, each seen once per elevation
  std::vector<double> near_side_elevations_deg = {35, 55};
  double near_side_distance_m = 0.40;
  double min_depth_m = 0.1, max_depth_m = 1.5;
  double buffer_m = 0.02;  ///< robot spheres from the prior
  double cell_m = 0.02;    ///< coverage grid
  int min_views_per_cell = 3;
  uint64_t seed = 1;
  /// Empty when valid, else the field and its limit.
  std::string validate() const;
  /// A wrist camera 5 cm beside the flange, 5 cm behind the tool point, looking along the tool.
  static Eigen::Isometry3d defaultHandEye();
};

struct ScanView {
  Eigen::Isometry3d T_base_camera = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d T_base_tcp = Eigen::Isometry3d::Identity();
  Eigen::VectorXd q;
};

struct ScanPlan {
  std::vector<ScanView> views;  ///< in tour order from the start configuration
  double coverage = 0;          ///< share of cells seen by at least min_views_per_cell views
  int candidates = 0, unreachable = 0;
};

/// Throws std::invalid_argument when `options` or the workspace is invalid.
ScanPlan planScan(const model::RobotModel& model, const Eigen::AlignedBox3d& workspace,
                  double table_top_z, const Eigen::VectorXd& q_start,
                  const ScanPlanOptions& options = {});

/// Smallest clearance (metres) of the robot's environment spheres at `q` from the prior.
double priorClearance(const model::RobotModel& model, const Eigen::AlignedBox3d& workspace,
                      double table_top_z, const Eigen::VectorXd& q);

/// Coverage of `views` over the workspace cells (see the header comment).
double scanCoverage(const std::vector<ScanView>& views, const Eigen::AlignedBox3d& workspace,
                    const ScanPlanOptions& options);

}  // namespace ngpmpc::robot
