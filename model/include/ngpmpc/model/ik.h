#pragma once
// Inverse kinematics of the tip pose by damped least squares, from several seeds.

#include <Eigen/Geometry>
#include <functional>
#include <optional>

#include "ngpmpc/model/robot_model.h"

namespace ngpmpc::model {

struct IkOptions {
  int max_iterations = 200;
  double position_tolerance_m = 1e-4;
  double rotation_tolerance_rad = 1e-3;
  double damping = 0.05;
  int restarts = 12;  ///< random seeds tried after the given one
  uint64_t seed = 1;
};

/// A configuration within the joint limits whose tip pose matches `T_base_goal`, and for which
/// `accept` (if given, for example a clearance test) holds; nothing if no seed converges.
std::optional<Eigen::VectorXd> solveIk(
    const RobotModel& model, const Eigen::Isometry3d& T_base_goal, const Eigen::VectorXd& q_seed,
    const IkOptions& options = {}, const std::function<bool(const Eigen::VectorXd&)>& accept = {});

}  // namespace ngpmpc::model
