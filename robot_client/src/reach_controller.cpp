#include "ngpmpc/robot/reach_controller.h"

namespace ngpmpc::robot {

ReachController::ReachController(const RobotModel& model, const EsdfMap& map,
                                 const MppiOptions& options)
    : model_(model), controller_(model, map, options) {}

void ReachController::plan(const Eigen::VectorXd& q_start, const Eigen::Isometry3d& T_goal,
                           double safe_z_m, bool guidance, uint64_t seed) {
  goal_ = T_goal;
  guide_.reset();
  controller_.reset();
  if (guidance) {
    guide_.emplace(
        model_, q_start, liftTravelDescend(model_.tipPose(q_start), T_goal, safe_z_m),
        [&](const Eigen::VectorXd& c) { return controller_.clearance(c); },
        controller_.options().buffer_m, seed);
    if (!guide_->valid()) guide_.reset();
  }
}

ControlStatus ReachController::step(const Eigen::VectorXd& q, const Eigen::VectorXd& qd,
                                    JointCommand* command) {
  if (guide_) {
    const Eigen::VectorXd& ref = guide_->reference(q);
    controller_.setGoal(guide_->referencePose(), &ref);
  } else {
    controller_.setGoal(goal_);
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
