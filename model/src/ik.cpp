#include "ngpmpc/model/ik.h"

#include <random>

namespace ngpmpc::model {

namespace {

Eigen::Matrix<double, 6, 1> poseError(const Eigen::Isometry3d& T, const Eigen::Isometry3d& goal) {
  Eigen::Matrix<double, 6, 1> e;
  e.head<3>() = goal.translation() - T.translation();
  const Eigen::AngleAxisd aa(goal.linear() * T.linear().transpose());
  e.tail<3>() = aa.axis() * aa.angle();
  return e;
}

std::optional<Eigen::VectorXd> descend(const RobotModel& model, const Eigen::Isometry3d& goal,
                                       Eigen::VectorXd q, const IkOptions& o) {
  const double lambda2 = o.damping * o.damping;
  for (int it = 0; it < o.max_iterations; ++it) {
    const Eigen::Matrix<double, 6, 1> e = poseError(model.tipPose(q), goal);
    if (e.head<3>().norm() < o.position_tolerance_m &&
        e.tail<3>().norm() < o.rotation_tolerance_rad)
      return q;
    const Eigen::MatrixXd J = model.tipJacobian(q);
    const Eigen::Matrix<double, 6, 6> JJt =
        J * J.transpose() + lambda2 * Eigen::Matrix<double, 6, 6>::Identity();
    Eigen::VectorXd dq = J.transpose() * JJt.ldlt().solve(e);
    const double step = dq.cwiseAbs().maxCoeff();
    if (step > 0.3) dq *= 0.3 / step;
    q = model.clampToLimits(q + dq);
  }
  return std::nullopt;
}

}  // namespace

std::optional<Eigen::VectorXd> solveIk(const RobotModel& model, const Eigen::Isometry3d& goal,
                                       const Eigen::VectorXd& q_seed, const IkOptions& o,
                                       const std::function<bool(const Eigen::VectorXd&)>& accept) {
  std::mt19937_64 rng(o.seed);
  const JointLimits& lim = model.limits();
  for (int attempt = 0; attempt <= o.restarts; ++attempt) {
    Eigen::VectorXd seed = model.clampToLimits(q_seed);
    if (attempt > 0) {
      std::uniform_real_distribution<double> u(0, 1);
      for (int j = 0; j < model.dof(); ++j)
        seed[j] = lim.lower[j] + u(rng) * (lim.upper[j] - lim.lower[j]);
    }
    const auto q = descend(model, goal, seed, o);
    if (q && model.withinLimits(*q) && (!accept || accept(*q))) return q;
  }
  return std::nullopt;
}

}  // namespace ngpmpc::model
