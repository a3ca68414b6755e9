#pragma once
// Guidance for MPPI over long reaches among tall objects: a purely local controller stalls in
// front of an object taller than the path between start and goal. The reach is split into
// lift, travel and descend legs (up to a safe height above the start, across at that height,
// down onto the goal), and a collision-free joint-space path through them draws MPPI along.
// MPPI still checks every sphere itself; the guide only moves its goal.

#include <Eigen/Geometry>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "ngpmpc/model/robot_model.h"

namespace ngpmpc::robot {

/// Waypoints of the lift, travel and descend legs from `T_start` to `T_goal` (the last one is
/// the goal). `safe_z_m`: the travel height, above every obstacle (for example the workspace's
/// top plus the hand's length). Short hops (under 6 cm across) go straight to the goal.
std::vector<Eigen::Isometry3d> liftTravelDescend(const Eigen::Isometry3d& T_start,
                                                 const Eigen::Isometry3d& T_goal, double safe_z_m);

/// A collision-free path in joint space through the legs' waypoints (a small waypoint graph:
/// each waypoint's IK solutions are tried until the straight joint-space segment to it keeps the
/// clearance), and a moving reference along it for MPPI: the controller is drawn towards a
/// point a little ahead of the arm's progress, and MPPI keeps every sphere clear while it goes.
/// An arm that starts inside the buffer on the map (the map has an obstacle where the arm is)
/// gets a path that only moves away from it until the buffer is clear.
class JointPathGuide {
 public:
  /// `clearance(q)`: the smallest sphere clearance at q by the controller's own map.
  /// Fails (valid() false) when no waypoint sequence with clear segments is found.
  JointPathGuide(const model::RobotModel& model, const Eigen::VectorXd& q_start,
                 const std::vector<Eigen::Isometry3d>& waypoints,
                 const std::function<double(const Eigen::VectorXd&)>& clearance, double buffer_m,
                 uint64_t seed = 1);
  bool valid() const { return !path_.empty(); }
  /// Why no path was found (empty when valid): the waypoint and the best clearance seen there.
  const std::string& failure() const { return failure_; }
  /// The failure was a waypoint without any IK solution (as opposed to one without a clear one).
  bool unreachable() const { return unreachable_; }
  /// The failure was at the first or the last waypoint (the start's or the goal's own
  /// surroundings, which no other travel height changes).
  bool failedAtEnds() const { return failed_at_ends_; }
  /// The configuration to be drawn towards now, and its tool pose.
  const Eigen::VectorXd& reference(const Eigen::VectorXd& q);
  const Eigen::Isometry3d& referencePose() const { return reference_pose_; }
  const std::vector<Eigen::VectorXd>& path() const { return path_; }

 private:
  const model::RobotModel& model_;
  std::vector<Eigen::VectorXd> path_;
  Eigen::VectorXd fallback_;
  std::string failure_;
  bool unreachable_ = false;
  bool failed_at_ends_ = false;
  size_t progress_ = 0;
  Eigen::Isometry3d reference_pose_ = Eigen::Isometry3d::Identity();
};

}  // namespace ngpmpc::robot
