#include "ngpmpc/robot/reach.h"

#include <cstdio>
#include <limits>

#include "ngpmpc/model/ik.h"

namespace ngpmpc::robot {

std::vector<Eigen::Isometry3d> liftTravelDescend(const Eigen::Isometry3d& start,
                                                 const Eigen::Isometry3d& goal, double safe_z) {
  std::vector<Eigen::Isometry3d> waypoints;
  const double direct = (goal.translation() - start.translation()).head<2>().norm();
  // Short hops stay low: only lift when the path crosses more than a hand's width.
  if (direct > 0.06) {
    Eigen::Isometry3d lift = start, over = goal;
    lift.translation().z() = std::max(start.translation().z(), safe_z);
    lift.linear() = goal.linear();
    over.translation().z() = std::max(goal.translation().z(), safe_z);
    waypoints = {lift, over};
  }
  waypoints.push_back(goal);
  return waypoints;
}

namespace {
constexpr double kStepRad = 0.04;           // joint-space resolution of the path and its checks
constexpr size_t kLookahead = 20;           // path points ahead of the arm's progress
constexpr double kEscapeTolerance = 0.002;  // clearance given up while leaving a map obstacle
constexpr int kMaxSkipped = 4;              // intermediate waypoints passed over in one path
}  // namespace

JointPathGuide::JointPathGuide(const model::RobotModel& model, const Eigen::VectorXd& q_start,
                               const std::vector<Eigen::Isometry3d>& waypoints,
                               const std::function<double(const Eigen::VectorXd&)>& clearance,
                               double buffer_m, uint64_t seed)
    : model_(model) {
  // The clearance every path point keeps: the buffer, or, while the arm starts closer than the
  // buffer to an obstacle on the map (the map is wrong there, or the arm is touching), the best
  // clearance reached so far less a tolerance, so that the path can only move away from it.
  auto walk = [&](const Eigen::VectorXd& a, const Eigen::VectorXd& b,
                  double floor) -> std::optional<double> {
    const int n = std::max(1, int(std::ceil((b - a).cwiseAbs().maxCoeff() / kStepRad)));
    for (int i = 1; i <= n; ++i) {
      const double c = clearance(a + (b - a) * (double(i) / n));
      if (c < floor) return std::nullopt;
      floor = std::min(buffer_m, std::max(floor, c - kEscapeTolerance));
    }
    return floor;
  };
  const double at_start = clearance(q_start);
  double floor = at_start >= buffer_m ? buffer_m : at_start - kEscapeTolerance;
  // Dense Cartesian waypoints (every few centimetres along each leg, orientation slerped), each
  // solved from the previous node: the route then stays on one branch of the arm's redundancy.
  std::vector<Eigen::Isometry3d> dense;
  Eigen::Isometry3d from = model.tipPose(q_start);
  for (const Eigen::Isometry3d& to : waypoints) {
    const Eigen::Quaterniond qa(from.linear()), qb(to.linear());
    const double angle = qa.angularDistance(qb);
    const int n =
        std::max(1, int(std::ceil(std::max((to.translation() - from.translation()).norm() / 0.04,
                                           angle / 0.15))));
    for (int i = 1; i <= n; ++i) {
      const double f = double(i) / n;
      Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
      T.linear() = qa.slerp(f, qb).toRotationMatrix();
      T.translation() = from.translation() + f * (to.translation() - from.translation());
      dense.push_back(T);
    }
    from = to;
  }
  std::vector<Eigen::VectorXd> nodes{q_start};
  int skipped = 0;
  for (size_t w = 0; w < dense.size(); ++w) {
    // Several IK solutions, the first from the previous node (the nearest branch); keep the one
    // with the shortest joint-space segment, so that the route does not swing through far
    // branches of the arm's redundancy.
    std::optional<Eigen::VectorXd> found;
    double found_len = std::numeric_limits<double>::infinity();
    double best_clearance = -std::numeric_limits<double>::infinity();
    for (int attempt = 0; attempt < 8; ++attempt) {
      model::IkOptions ik;
      ik.seed = seed + 7919 * w + attempt;
      ik.restarts = attempt == 0 ? 0 : 4;
      const auto q =
          model::solveIk(model, dense[w], nodes.back(), ik, [&](const Eigen::VectorXd& c) {
            const double at = clearance(c);
            best_clearance = std::max(best_clearance, at);
            return at >= floor && walk(nodes.back(), c, floor).has_value();
          });
      if (!q) continue;
      const double len = (*q - nodes.back()).cwiseAbs().maxCoeff();
      if (len < found_len) {
        found = q;
        found_len = len;
      }
      if (attempt == 0 && len < 0.3) break;  // the nearest branch is a short step
    }
    // An intermediate waypoint is only a hint: when the arm cannot reach it clear with that
    // orientation (close to the base it folds into itself), the next one is tried from the same
    // node, and the joint-space segment to it is checked all the same.
    if (!found && w + 1 < dense.size() && skipped < kMaxSkipped) {
      ++skipped;
      continue;
    }
    if (!found) {  // no clear route: the guide is invalid, MPPI goes unguided
      unreachable_ = best_clearance == -std::numeric_limits<double>::infinity();
      failed_at_ends_ = w == 0 || w + 1 == dense.size();
      const Eigen::Vector3d p = dense[w].translation();
      char text[240];
      const int n = std::snprintf(text, sizeof text,
                                  "waypoint %zu of %zu (tool at %.3f %.3f %.3f m): ", w + 1,
                                  dense.size(), p.x(), p.y(), p.z());
      if (unreachable_)
        std::snprintf(text + n, sizeof text - size_t(n), "no IK solution");
      else
        std::snprintf(
            text + n, sizeof text - size_t(n), "%s, best clearance %.2f cm",
            best_clearance < floor ? "clearance below the buffer" : "segment to it not clear",
            100 * best_clearance);
      failure_ = text;
      return;
    }
    floor = *walk(nodes.back(), *found, floor);
    nodes.push_back(*found);
  }
  for (size_t i = 0; i + 1 < nodes.size(); ++i) {
    const int n =
        std::max(1, int(std::ceil((nodes[i + 1] - nodes[i]).cwiseAbs().maxCoeff() / kStepRad)));
    for (int k = 0; k < n; ++k)
      path_.push_back(nodes[i] + (nodes[i + 1] - nodes[i]) * (double(k) / n));
  }
  path_.push_back(nodes.back());
}

const Eigen::VectorXd& JointPathGuide::reference(const Eigen::VectorXd& q) {
  if (path_.empty()) {  // invalid guide: stay where the arm is
    fallback_ = q;
    reference_pose_ = model_.tipPose(q);
    return fallback_;
  }
  // Progress: the nearest path point at or beyond the current progress, within the lookahead.
  size_t best = progress_;
  double best_d = (path_[progress_] - q).norm();
  for (size_t i = progress_; i < std::min(path_.size(), progress_ + 4 * kLookahead); ++i) {
    const double d = (path_[i] - q).norm();
    if (d < best_d) {
      best_d = d;
      best = i;
    }
  }
  progress_ = best;
  const Eigen::VectorXd& ref = path_[std::min(path_.size() - 1, progress_ + kLookahead)];
  reference_pose_ = model_.tipPose(ref);
  return ref;
}

}  // namespace ngpmpc::robot
