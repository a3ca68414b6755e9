#pragma once
// The Table II protocol of spec/scene-format.md: admissible start and goal poses, closed-loop
// runs of the MPPI controller on a simulated arm, and the control metrics against exact ground
// truth.

#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "ngpmpc/model/robot_model.h"
#include "ngpmpc/robot/esdf_map.h"
#include "ngpmpc/robot/mppi.h"
#include "ngpmpc/sim/ground_truth.h"

namespace ngpmpc {
class Progress;
}

namespace ngpmpc::sim {

struct ControlEvalOptions {
  int pairs = 20;
  uint64_t seed = 1;
  double height_m = 0.10;  ///< TCP height above the table top
  double buffer_m = 0.01;  ///< admissibility clearance and the controller's buffer
  int steps = 500;
  double rate_hz = 50.0;
  double success_radius_m = 0.01;
  robot::MppiOptions mppi;
  bool guidance = true;  ///< joint-space path through lift-travel-descend legs (robot/reach.h)
  int max_draws = 5000;  ///< pose draws before giving up on finding admissible pairs
};

struct AdmissiblePose {
  Eigen::Isometry3d T_base_tcp;
  Eigen::VectorXd q;
};

struct RunResult {
  AdmissiblePose start, goal;
  double max_penetration_m = 0;
  double goal_error_m = 0;
  bool success = false;
  int hold_steps = 0;
  bool guided = false;        ///< a collision-free joint-space guide was found
  std::string guide_failure;  ///< why not, when it was not
  std::vector<Eigen::Vector3d> tcp_path;
};

struct ControlEvalResult {
  std::vector<RunResult> runs;
  std::vector<bool> reference_success;  ///< the same pairs with the ground-truth ESDF
  double max_penetration_cm = 0, goal_error_cm = 0, success_rate_pct = 0,
         paper_success_rate_pct = 0;
  double seconds = 0;
  /// The rates, the deepest penetration and the mean goal error from runs and
  /// reference_success (evaluateControl calls it; call it again after changing either).
  void summarize();
  nlohmann::json toJson() const;
};

/// Draws TCP poses (gripper down, random yaw, at the fixed height, x-y uniform over the
/// workspace) until one is admissible: IK within the joint limits with every sphere at least the
/// buffer clear of the ground truth. Returns nothing after `max_draws` draws.
std::optional<AdmissiblePose> drawAdmissiblePose(const GroundTruth& truth,
                                                 const model::RobotModel& model,
                                                 const ControlEvalOptions& options,
                                                 std::mt19937_64& rng);

/// One closed-loop run from `start` to `goal` with the controller on `map`.
RunResult runReach(const GroundTruth& truth, const model::RobotModel& model,
                   const robot::EsdfMap& map, const AdmissiblePose& start,
                   const AdmissiblePose& goal, const ControlEvalOptions& options);

/// The whole protocol on `map`; `reference` is the ground-truth ESDF for the paper's filtered
/// rate (when it is the same map, the runs are not repeated).
ControlEvalResult evaluateControl(const GroundTruth& truth, const model::RobotModel& model,
                                  const robot::EsdfMap& map, const robot::EsdfMap* reference,
                                  const ControlEvalOptions& options, Progress* progress = nullptr);

/// Top view of the scene with each run's TCP path (start circle, goal cross).
void plotPaths(const GroundTruth& truth, const ControlEvalResult& result,
               const std::filesystem::path& png);

}  // namespace ngpmpc::sim
