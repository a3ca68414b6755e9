#pragma once
// Camera trajectories over a scene's workspace. Poses map camera (OpenCV axes) to base frame.

#include <Eigen/Geometry>
#include <cstdint>
#include <vector>

#include "ngpmpc/sim/scene.h"

namespace ngpmpc::sim {

struct WristTrajectoryOptions {
  int views = 120;
  double min_distance_m = 0.4;  ///< camera to its look-at point
  double max_distance_m = 0.7;
  double min_elevation_deg = 35;
  double max_elevation_deg = 80;
  /// A wrist camera stays within the arm's reach: cameras farther than this from the
  /// shoulder (0, 0, 0.333) are not used.
  double max_reach_m = 1.0;
  double max_roll_deg = 10;
  uint32_t seed = 1;
};

/// Views like those of a wrist camera scanning the table: from every side the arm can reach,
/// at varied distances and elevations, each looking at a point of the workspace's lower part.
std::vector<Eigen::Isometry3d> wristTrajectory(const Scene& scene, const WristTrajectoryOptions& o);

/// `views` cameras evenly spaced on a circle around the workspace centre.
std::vector<Eigen::Isometry3d> orbitTrajectory(const Scene& scene, int views, double distance_m,
                                               double elevation_deg);

}  // namespace ngpmpc::sim
