#include "ngpmpc/robot/reach_controller.h"

namespace ngpmpc::robot {

ReachController::ReachController(const model::RobotModel& model, const EsdfMap& map,
                                 const MppiOptions& options)
    : model_(model), controller_(model, map, options) {}

void ReachController::plan(const Eigen::VectorXd& q_start, const Eigen::Isometry3d& T_goal,
                           double safe_z_m, bool guidance, uint64_t seed,
                           const Eigen::VectorXd& q_goal) {
  goal_ = T_goal;
  q_goal_ = q_goal;
  guide_.reset();
  guide_failure_.clear();
  controller_.reset();
  if (!guidance) return;
  // When no path is found at the travel height, lower ones are tried (close to the base or far
  // from it the arm cannot reach as high with the gripper down, and a branch of the arm's
  // redundancy that works up there may swing through the table lower down); a failure at the
  // start or at the goal itself does not depend on it.
  const Eigen::Isometry3d T_start = model_.tipPose(q_start);
  const double lowest = std::max(T_start.translation().z(), T_goal.translation().z()) + 0.05;
  for (double z = safe_z_m;; z -= 0.025) {
    const std::vector<Eigen::Isometry3d> legs = liftTravelDescend(T_start, T_goal, z);
    // The buffer is kept from the map; the arm's own spheres only must not overlap (as in MPPI).
    const double buffer = controller_.options().buffer_m;
    guide_.emplace(
        model_, q_start, legs,
        [&](const Eigen::VectorXd& c) { return controller_.clearance(c, buffer); }, buffer, seed);
    if (guide_->valid()) {
      guide_failure_.clear();
      return;
    }
    if (guide_failure_.empty()) guide_failure_ = guide_->failure();
    const bool retry = legs.size() > 1 && !guide_->failedAtEnds() && z - 0.025 >= lowest;
    guide_.reset();
    if (!retry) {
      if (z < safe_z_m)
        guide_failure_ += "; also with the travel down to " + std::to_string(z).substr(0, 5) + " m";
      return;
    }
  }
}

ControlStatus ReachController::step(const Eigen::VectorXd& q, const Eigen::VectorXd& qd,
                                    JointCommand* command) {
  if (guide_) {
    const Eigen::VectorXd& ref = guide_->reference(q);
    controller_.setGoal(guide_->referencePose(), &ref);
  } else {
    controller_.setGoal(goal_, q_goal_.size() > 0 ? &q_goal_ : nullptr);
  }
  return controller_.step(q, qd, command);
}

Eigen::Isometry3d gripperDownPose(const Eigen::Vector3d& position, double yaw_rad) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = (Eigen::AngleAxisd(yaw_rad, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() = position;
  return T;
}

}  // namespace ngpmpc::robot
