#include "ngpmpc/sim/control_eval.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <chrono>
#include <cmath>
#include <stdexcept>
#include <string>

#include "ngpmpc/common/progress.h"
#include "ngpmpc/model/ik.h"
#include "ngpmpc/robot/reach_controller.h"
#include "ngpmpc/sim/simulated_arm.h"

namespace ngpmpc::sim {
namespace {

// A comfortable configuration above the table, turned towards the target, that seeds IK first:
// it leads to the natural elbow-up, wrist-down branch rather than a contorted one at the limits.
Eigen::VectorXd readySeed(const model::RobotModel& model, const Eigen::Vector3d& target) {
  Eigen::VectorXd q = 0.5 * (model.limits().lower + model.limits().upper);
  if (model.dof() == 7) q << 0.0, 0.3, 0.0, -2.2, 0.0, 2.5, 0.785;
  q[0] = std::atan2(target.y(), target.x());
  return model.clampToLimits(q);
}

double minClearance(const GroundTruth& truth, const model::RobotModel& model,
                    const Eigen::VectorXd& q, double* penetration = nullptr) {
  std::vector<Eigen::Isometry3d> poses;
  std::vector<Eigen::Vector3d> centres;
  model.linkPoses(q, &poses);
  model.sphereCentres(poses, &centres);
  double best = std::numeric_limits<double>::infinity(), pen = 0;
  for (const int s : model.environmentSpheres()) {
    const double r = model.spheres()[s].radius_m;
    const double g = truth.signedDistance(centres[s]);
    best = std::min(best, g - r);
    pen = std::max(pen, r - g);
  }
  if (penetration) *penetration = std::max(0.0, pen);
  return best;
}

}  // namespace

std::optional<AdmissiblePose> drawAdmissiblePose(const GroundTruth& truth,
                                                 const model::RobotModel& model,
                                                 const ControlEvalOptions& o,
                                                 std::mt19937_64& rng) {
  const Scene& s = truth.scene();
  std::uniform_real_distribution<double> ux(s.workspace_min.x(), s.workspace_max.x());
  std::uniform_real_distribution<double> uy(s.workspace_min.y(), s.workspace_max.y());
  std::uniform_real_distribution<double> uyaw(-M_PI, M_PI);
  for (int draw = 0; draw < o.max_draws; ++draw) {
    // Gripper pointing straight down, random yaw about the vertical.
    const double yaw = uyaw(rng);
    const Eigen::Isometry3d T =
        robot::gripperDownPose(Eigen::Vector3d(ux(rng), uy(rng), s.table.top_z + o.height_m), yaw);
    model::IkOptions ik;
    ik.seed = rng();
    const auto q = model::solveIk(
        model, T, readySeed(model, T.translation()), ik,
        [&](const Eigen::VectorXd& c) { return minClearance(truth, model, c) >= o.buffer_m; });
    if (q) return AdmissiblePose{T, *q};
  }
  return std::nullopt;
}

RunResult runReach(const GroundTruth& truth, const model::RobotModel& model,
                   const robot::EsdfMap& map, const AdmissiblePose& start,
                   const AdmissiblePose& goal, const ControlEvalOptions& o) {
  RunResult r;
  r.start = start;
  r.goal = goal;
  robot::MppiOptions mo = o.mppi;
  mo.buffer_m = o.buffer_m;
  mo.dt_s = 1.0 / o.rate_hz;
  robot::ReachController reach(model, map, mo);
  reach.plan(start.q, goal.T_base_tcp, truth.scene().workspace_max.z() + 0.12, o.guidance, o.seed);
  SimulatedArm arm(model, start.q);
  r.guided = reach.guided();
  r.guide_failure = reach.guideFailure();
  robot::JointCommand cmd{Eigen::VectorXd(model.dof()), Eigen::VectorXd(model.dof())};
  std::vector<Eigen::Isometry3d> poses;
  for (int step = 0; step < o.steps; ++step) {
    model.linkPoses(arm.q(), &poses);
    r.tcp_path.push_back(poses.back().translation());
    if (reach.step(arm.q(), arm.qd(), &cmd) != robot::ControlStatus::kOk) ++r.hold_steps;
    arm.advance(cmd.q, cmd.qd, 1.0 / o.rate_hz);
    double pen;
    minClearance(truth, model, arm.q(), &pen);
    r.max_penetration_m = std::max(r.max_penetration_m, pen);
  }
  const Eigen::Vector3d final_tcp = model.tipPose(arm.q()).translation();
  r.tcp_path.push_back(final_tcp);
  r.goal_error_m = (final_tcp - goal.T_base_tcp.translation()).norm();
  r.success = r.goal_error_m <= o.success_radius_m && r.max_penetration_m == 0.0;
  return r;
}

ControlEvalResult evaluateControl(const GroundTruth& truth, const model::RobotModel& model,
                                  const robot::EsdfMap& map, const robot::EsdfMap* reference,
                                  const ControlEvalOptions& o, Progress* progress) {
  const auto t0 = std::chrono::steady_clock::now();
  std::mt19937_64 rng(o.seed);
  std::vector<std::pair<AdmissiblePose, AdmissiblePose>> pairs;
  while (int(pairs.size()) < o.pairs) {
    auto a = drawAdmissiblePose(truth, model, o, rng);
    auto b = a ? drawAdmissiblePose(truth, model, o, rng) : std::nullopt;
    if (!a || !b)
      throw std::runtime_error("no admissible poses found in " + std::to_string(o.max_draws) +
                               " draws: is the workspace reachable by the robot?");
    pairs.emplace_back(*a, *b);
  }
  ControlEvalResult result;
  for (const auto& [a, b] : pairs) {
    result.runs.push_back(runReach(truth, model, map, a, b, o));
    if (progress) progress->advance();
    bool ref = result.runs.back().success;
    if (reference && reference != &map) {
      ref = runReach(truth, model, *reference, a, b, o).success;
      if (progress) progress->advance();
    }
    result.reference_success.push_back(ref);
  }
  result.summarize();
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

void ControlEvalResult::summarize() {
  if (reference_success.size() != runs.size())
    throw std::invalid_argument("control eval: " + std::to_string(reference_success.size()) +
                                " reference outcomes for " + std::to_string(runs.size()) + " runs");
  max_penetration_cm = goal_error_cm = 0;
  int success = 0, ref_total = 0, ref_success = 0;
  for (size_t i = 0; i < runs.size(); ++i) {
    const RunResult& r = runs[i];
    max_penetration_cm = std::max(max_penetration_cm, 100 * r.max_penetration_m);
    goal_error_cm += 100 * r.goal_error_m / double(runs.size());
    success += r.success;
    if (reference_success[i]) {
      ++ref_total;
      ref_success += r.success;
    }
  }
  success_rate_pct = runs.empty() ? 0.0 : 100.0 * success / double(runs.size());
  paper_success_rate_pct = ref_total ? 100.0 * ref_success / ref_total : 0.0;
}

nlohmann::json ControlEvalResult::toJson() const {
  nlohmann::json runs_json = nlohmann::json::array();
  for (size_t i = 0; i < runs.size(); ++i) {
    const RunResult& r = runs[i];
    auto v = [](const Eigen::Vector3d& p) { return nlohmann::json{p.x(), p.y(), p.z()}; };
    runs_json.push_back({{"start", v(r.start.T_base_tcp.translation())},
                         {"goal", v(r.goal.T_base_tcp.translation())},
                         {"final", v(r.tcp_path.back())},
                         {"goal_error_cm", 100 * r.goal_error_m},
                         {"max_penetration_cm", 100 * r.max_penetration_m},
                         {"success", r.success},
                         {"reference_success", bool(reference_success[i])},
                         {"hold_steps", r.hold_steps},
                         {"guided", r.guided},
                         {"guide_failure", r.guide_failure}});
  }
  return {{"max_penetration_cm", max_penetration_cm},
          {"goal_error_cm", goal_error_cm},
          {"success_rate_pct", success_rate_pct},
          {"paper_success_rate_pct", paper_success_rate_pct},
          {"pairs", int(runs.size())},
          {"seconds", seconds},
          {"runs", runs_json}};
}

void plotPaths(const GroundTruth& truth, const ControlEvalResult& result,
               const std::filesystem::path& png) {
  const Scene& s = truth.scene();
  const double px = 0.001;
  const int cols = int(std::lround((s.workspace_max.y() - s.workspace_min.y()) / px));
  const int rows = int(std::lround((s.workspace_max.x() - s.workspace_min.x()) / px));
  cv::Mat img(rows, cols, CV_8UC3);
  // Background: the height of the tallest solid under each pixel, as a grey level.
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      const double x = s.workspace_max.x() - (r + 0.5) * px,
                   y = s.workspace_max.y() - (c + 0.5) * px;
      double top = 0;
      for (double z = s.workspace_max.z(); z > s.table.top_z; z -= 0.01)
        if (truth.signedDistance({x, y, z}) < 0) {
          top = z - s.table.top_z;
          break;
        }
      const int g = 235 - int(std::lround(std::min(1.0, top / 0.225) * 170));
      img.at<cv::Vec3b>(r, c) = cv::Vec3b(g, g, g);
    }
  auto toPx = [&](const Eigen::Vector3d& p) {
    return cv::Point(int(std::lround((s.workspace_max.y() - p.y()) / px)),
                     int(std::lround((s.workspace_max.x() - p.x()) / px)));
  };
  for (const RunResult& r : result.runs) {
    const cv::Scalar colour = r.success ? cv::Scalar(40, 160, 40) : cv::Scalar(40, 40, 220);
    for (size_t i = 1; i < r.tcp_path.size(); ++i)
      cv::line(img, toPx(r.tcp_path[i - 1]), toPx(r.tcp_path[i]), colour, 2, cv::LINE_AA);
    cv::circle(img, toPx(r.start.T_base_tcp.translation()), 7, colour, 2, cv::LINE_AA);
    cv::drawMarker(img, toPx(r.goal.T_base_tcp.translation()), colour, cv::MARKER_CROSS, 16, 2);
  }
  cv::putText(img,
              cv::format("%s: success %.0f %%, max penetration %.2f cm", s.name.c_str(),
                         result.success_rate_pct, result.max_penetration_cm),
              {8, 18}, cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  if (!cv::imwrite(png.string(), img))
    throw std::runtime_error(png.string() + ": cannot write PNG");
}

}  // namespace ngpmpc::sim
