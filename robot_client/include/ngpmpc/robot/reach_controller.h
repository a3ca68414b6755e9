#pragma once
// One reach from the arm's present configuration to a tool pose: the MPPI controller, drawn
// along a collision-free joint-space guide through lift, travel and descend legs when one is
// found (reach.h). The same object runs in the in-process simulation (sim/control_eval) and on
// the robot over the joint bus (ngpmpc-robot), so both follow the same law.

#include <optional>
#include <string>

#include "ngpmpc/robot/mppi.h"
#include "ngpmpc/robot/reach.h"

namespace ngpmpc::robot {

class ReachController {
 public:
  /// Keeps references to model and map. Throws std::invalid_argument if `options` is invalid.
  ReachController(const model::RobotModel& model, const EsdfMap& map, const MppiOptions& options);

  /// Prepares a motion from `q_start` to `T_base_goal` (allocates: call before the loop).
  /// `safe_z_m`: travel height of the guide's legs; `guidance` false goes straight for the goal.
  /// `q_goal`, if not empty, is a configuration that reaches the goal (from IK): without a guide
  /// the rollouts are also drawn towards it in joint space (MppiController::setGoal's hint).
  void plan(const Eigen::VectorXd& q_start, const Eigen::Isometry3d& T_base_goal, double safe_z_m,
            bool guidance, uint64_t seed, const Eigen::VectorXd& q_goal = {});
  /// One control period from the measured state. No allocation, no exception.
  ControlStatus step(const Eigen::VectorXd& q, const Eigen::VectorXd& qd, JointCommand* command);
  /// After an interruption (the arm stopped): the warm start no longer applies.
  void restart() { controller_.reset(); }

  bool guided() const { return guide_.has_value(); }
  /// Why the last plan went unguided (empty when guided or when guidance was not asked for).
  const std::string& guideFailure() const { return guide_failure_; }

 private:
  const model::RobotModel& model_;
  MppiController controller_;
  std::optional<JointPathGuide> guide_;
  Eigen::Isometry3d goal_ = Eigen::Isometry3d::Identity();
  Eigen::VectorXd q_goal_;  ///< empty: no joint-space hint
  std::string guide_failure_;
};

/// Tool pose pointing straight down (tool z along the base's -z), turned by `yaw_rad` about the
/// vertical, at `position` (base frame, metres): the grasp poses of the Table II protocol.
Eigen::Isometry3d gripperDownPose(const Eigen::Vector3d& position, double yaw_rad);

}  // namespace ngpmpc::robot
