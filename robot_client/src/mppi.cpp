#include "ngpmpc/robot/mppi.h"

#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <stdexcept>

namespace ngpmpc::robot {
namespace {

// Counter-based normal samples: deterministic per (seed, step, particle, index) whatever the
// thread schedule, and free of allocation.
constexpr int kDenseSteps = 10;

uint64_t splitmix(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

double normal(uint64_t key) {
  const double u1 = (double(splitmix(key) >> 11) + 0.5) * 0x1.0p-53;
  const double u2 = (double(splitmix(key ^ 0xA5A5A5A5ull) >> 11) + 0.5) * 0x1.0p-53;
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

}  // namespace

std::string MppiOptions::validate() const {
  std::ostringstream e;
  if (particles < 8 || particles > 20000)
    e << "particles must be in [8, 20000] (got " << particles << ")";
  else if (horizon < 2 || horizon > 500)
    e << "horizon must be in [2, 500] (got " << horizon << ")";
  else if (!(dt_s > 0 && dt_s <= 0.2))
    e << "dt_s must be in (0, 0.2] (got " << dt_s << ")";
  else if (knots < 2 || knots > horizon)
    e << "knots must be in [2, horizon] (got " << knots << ")";
  else if (!(noise_fraction > 0 && noise_fraction <= 2))
    e << "noise_fraction must be in (0, 2]";
  else if (!(buffer_m >= 0 && buffer_m <= 0.2))
    e << "buffer_m must be in [0, 0.2] (got " << buffer_m << ")";
  else if (!(temperature > 0))
    e << "temperature must be > 0";
  return e.str();
}

MppiController::MppiController(const model::RobotModel& model, const EsdfMap& map,
                               const MppiOptions& o)
    : model_(model), map_(map), options_(o), n_(model.dof()) {
  if (const std::string err = o.validate(); !err.empty())
    throw std::invalid_argument("MPPI: " + err);
  mean_ = Eigen::MatrixXd::Zero(o.horizon, n_);
  noise_.assign(o.particles, Eigen::MatrixXd::Zero(o.horizon, n_));
  costs_.resize(o.particles);
  sorted_.resize(o.particles);
  weights_.resize(o.particles);
  const int slots = tbb::this_task_arena::max_concurrency() + 1;
  auto init = [&](Scratch& s) {
    s.poses.resize(model.linkCount());
    s.q.resize(n_);
    s.qd.resize(n_);
    s.a.resize(n_);
  };
  scratch_.resize(slots);
  for (Scratch& s : scratch_) init(s);
  init(main_scratch_);
}

void MppiController::setGoal(const Eigen::Isometry3d& T, const Eigen::VectorXd* q_hint) {
  goal_ = T;
  has_goal_ = true;
  has_hint_ = q_hint && q_hint->size() == n_ && q_hint->allFinite();
  if (has_hint_) q_hint_ = *q_hint;  // same size every time: no reallocation after the first
}

void MppiController::reset() { mean_.setZero(); }

void MppiController::sampleNoise(int k) {
  const int H = options_.horizon, M = options_.knots;
  const Eigen::VectorXd& amax = model_.limits().acceleration;
  {
    Eigen::MatrixXd& e = noise_[k];
    if (k == 0) {  // the warm-started mean itself
      e.setZero();
      return;
    }
    for (int j = 0; j < n_; ++j) {
      double prev = 0, next = 0;
      for (int t = 0; t < H; ++t) {
        const double pos = double(t) * (M - 1) / (H - 1);
        const int m = std::min(int(pos), M - 2);
        if (t == 0 || m != int(double(t - 1) * (M - 1) / (H - 1))) {
          const uint64_t key = splitmix(options_.seed ^ (step_count_ * 0x100000001B3ull)) ^
                               (uint64_t(k) << 32) ^ (uint64_t(j) << 16);
          prev = normal(key + 2 * uint64_t(m));
          next = normal(key + 2 * uint64_t(m + 1));
        }
        const double f = pos - m;
        e(t, j) = noise_scale_ * options_.noise_fraction * amax[j] * ((1 - f) * prev + f * next);
      }
    }
  }
}

double MppiController::collisionCost(const std::vector<Eigen::Isometry3d>& poses, bool self,
                                     bool* penetrates) const {
  const auto& spheres = model_.spheres();
  const double buffer = options_.buffer_m;
  const double skip_above = map_.topZ() + buffer + 0.05;
  double cost = 0;
  for (const int s : model_.environmentSpheres()) {
    const model::CollisionSphere& sphere = spheres[s];
    const Eigen::Vector3d c = poses[sphere.link] * sphere.centre_link;
    if (c.z() - sphere.radius_m > skip_above) continue;  // far above the map nothing is near
    const double clearance = map_.distance(c) - sphere.radius_m;
    if (clearance < buffer) {
      cost += options_.w_collision * (buffer - clearance);
      if (clearance < 0) {
        cost += options_.w_depth * (-clearance);
        *penetrates = true;
      }
    }
  }
  if (self) {
    for (const auto& g : model_.selfCollisionGroups()) {
      const double apart = (poses[g.link_a] * g.centre_a - poses[g.link_b] * g.centre_b).norm();
      if (apart > g.radius_a + g.radius_b) continue;  // the links' bounds do not meet
      for (const auto& [a, b] : g.pairs) {
        const double gap =
            (poses[g.link_a] * spheres[a].centre_link - poses[g.link_b] * spheres[b].centre_link)
                .norm() -
            spheres[a].radius_m - spheres[b].radius_m;
        if (gap < 0) cost += options_.w_depth * (-gap);
      }
    }
  }
  return cost;
}

double MppiController::rollout(int k, const Eigen::VectorXd& q0, const Eigen::VectorXd& qd0,
                               int slot) {
  Scratch& s = scratch_[slot];
  const model::JointLimits& lim = model_.limits();
  const int H = options_.horizon;
  const double dt = options_.dt_s;
  s.q = q0;
  s.qd = qd0;
  double cost = 0;
  const Eigen::Vector3d goal_p = goal_.translation();
  const Eigen::Matrix3d goal_R = goal_.linear();
  for (int t = 0; t < H; ++t) {
    s.a = (mean_.row(t) + noise_[k].row(t)).transpose();
    if (k == 1) s.a = -s.qd / dt;  // the braking particle: stop as hard as the limits allow
    s.a = s.a.cwiseMax(-lim.acceleration).cwiseMin(lim.acceleration);
    noise_[k].row(t) = s.a.transpose() - mean_.row(t);  // what was actually applied
    s.qd += s.a * dt;
    s.q += s.qd * dt;
    double limit_cost = 0;
    for (int j = 0; j < n_; ++j) {
      const double margin = 0.02;
      limit_cost += options_.w_limits * (std::max(0.0, s.q[j] - (lim.upper[j] - margin)) +
                                         std::max(0.0, (lim.lower[j] + margin) - s.q[j]));
      limit_cost += options_.w_velocity * std::max(0.0, std::abs(s.qd[j]) - lim.velocity[j]);
      // Stopping term: the arm must be able to brake before the limit it is moving towards.
      const double room = s.qd[j] > 0 ? lim.upper[j] - s.q[j] : s.q[j] - lim.lower[j];
      const double braking = s.qd[j] * s.qd[j] / (2 * lim.acceleration[j]);
      limit_cost += options_.w_stop * std::max(0.0, braking - room);
      const double an = s.a[j] / lim.acceleration[j];
      limit_cost += options_.w_smooth * an * an;
    }
    // Geometry at every step of the first 10 (200 ms), then at every other step with twice the
    // weight: the far horizon only steers, the near one keeps the arm clear.
    const bool near = t < kDenseSteps;
    const bool evaluate = near || (t - kDenseSteps) % 2 == 1 || t == H - 1;
    cost += limit_cost;
    if (!evaluate) continue;
    const double weight = near || (t == H - 1 && (t - kDenseSteps) % 2 == 0) ? 1.0 : 2.0;
    model_.linkPoses(s.q, &s.poses);
    bool penetrates = false;
    const bool self = t == 0 || t == H / 2 || t == H - 1;
    const double coll = collisionCost(s.poses, self, &penetrates);
    const Eigen::Isometry3d& tcp = s.poses.back();
    const double pos_err = (tcp.translation() - goal_p).norm();
    const double rot_err = 0.5 * (3.0 - (goal_R.transpose() * tcp.linear()).trace());  // 1 - cos
    double goal = options_.w_position * pos_err + options_.w_orientation * rot_err;
    if (has_hint_) goal += options_.w_joint * (s.q - q_hint_).norm();
    goal += options_.w_damping * s.qd.squaredNorm();
    if (t == H - 1)
      goal = goal * options_.terminal_factor + options_.w_terminal_velocity * s.qd.squaredNorm();
    cost += weight * (goal + coll + (penetrates ? options_.w_penetration : 0.0));
  }
  return cost;
}

void MppiController::brake(const Eigen::VectorXd& q, const Eigen::VectorXd& qd,
                           JointCommand* c) const {
  const model::JointLimits& lim = model_.limits();
  const double dt = options_.dt_s;
  for (int j = 0; j < n_; ++j) {
    const double v = std::isfinite(qd[j]) ? qd[j] : 0.0;
    const double dv = std::clamp(-v, -lim.acceleration[j] * dt, lim.acceleration[j] * dt);
    c->qd[j] = std::clamp(v + dv, -lim.velocity[j], lim.velocity[j]);
    const double qj = std::isfinite(q[j]) ? q[j] : 0.5 * (lim.lower[j] + lim.upper[j]);
    c->q[j] = std::clamp(qj + c->qd[j] * dt, lim.lower[j], lim.upper[j]);
  }
}

double MppiController::penetration(const Eigen::VectorXd& q) {
  model_.linkPoses(q, &main_scratch_.poses);
  return penetrationOf(main_scratch_.poses);
}

double MppiController::penetrationOf(const std::vector<Eigen::Isometry3d>& poses) const {
  double total = 0;
  for (const int i : model_.environmentSpheres()) {
    const model::CollisionSphere& s = model_.spheres()[i];
    total += std::max(0.0, s.radius_m - map_.distance(poses[s.link] * s.centre_link));
  }
  return total;
}

double MppiController::clearance(const Eigen::VectorXd& q, double self_offset_m) const {
  std::vector<Eigen::Isometry3d> poses;
  std::vector<Eigen::Vector3d> centres;
  model_.linkPoses(q, &poses);
  model_.sphereCentres(poses, &centres);
  double best = std::numeric_limits<double>::infinity();
  for (const int s : model_.environmentSpheres())
    best = std::min(best, map_.distance(centres[s]) - model_.spheres()[s].radius_m);
  for (const auto& [a, b] : model_.selfCollisionPairs())
    best = std::min(best, (centres[a] - centres[b]).norm() - model_.spheres()[a].radius_m -
                              model_.spheres()[b].radius_m + self_offset_m);
  return best;
}

ControlStatus MppiController::step(const Eigen::VectorXd& q, const Eigen::VectorXd& qd,
                                   JointCommand* c) {
  ++step_count_;
  if (!map_.valid() || !q.allFinite() || !qd.allFinite()) {
    brake(q, qd, c);
    return ControlStatus::kMapInvalid;
  }
  if (!has_goal_) {
    brake(q, qd, c);
    return ControlStatus::kHold;
  }
  // Exploration shrinks near the goal (as STORM adapts its covariance): far away it must find a
  // way, close by, large accelerations only overshoot.
  // One forward kinematics of the measured state serves this and the safety check below.
  double now_penetration;
  {
    Scratch& s = main_scratch_;
    model_.linkPoses(q, &s.poses);
    const double err = (s.poses.back().translation() - goal_.translation()).norm();
    noise_scale_ = std::clamp(err / options_.noise_radius_m, 0.02, 1.0);
    now_penetration = penetrationOf(s.poses);
  }
  const int K = options_.particles;
  tbb::parallel_for(tbb::blocked_range<int>(0, K, 16), [&](const tbb::blocked_range<int>& r) {
    const int slot =
        std::max(0, tbb::this_task_arena::current_thread_index()) % int(scratch_.size());
    for (int k = r.begin(); k < r.end(); ++k) {
      sampleNoise(k);
      costs_[k] = rollout(k, q, qd, slot);
    }
  });
  double best = std::numeric_limits<double>::infinity();
  int finite = 0;
  for (int k = 0; k < K; ++k)
    if (std::isfinite(costs_[k])) {
      best = std::min(best, costs_[k]);
      sorted_[finite++] = costs_[k];
    }
  if (finite == 0) {
    brake(q, qd, c);
    return ControlStatus::kHold;
  }
  // The temperature scales with the spread between the best and the median rollout: robust to
  // the few rollouts that hit an obstacle, whose huge costs would otherwise flatten the weights.
  std::nth_element(sorted_.begin(), sorted_.begin() + finite / 2, sorted_.begin() + finite);
  const double lambda = options_.temperature * std::max(sorted_[finite / 2] - best, 1e-9);
  double total = 0;
  for (int k = 0; k < K; ++k) {
    weights_[k] = std::isfinite(costs_[k]) ? std::exp(-(costs_[k] - best) / lambda) : 0.0;
    total += weights_[k];
  }
  for (int k = 0; k < K; ++k) mean_.noalias() += (weights_[k] / total) * noise_[k];
  last_best_cost_ = best;

  // The command: the first action of the updated mean, within every limit.
  const model::JointLimits& lim = model_.limits();
  const double dt = options_.dt_s;
  for (int j = 0; j < n_; ++j) {
    const double a = std::clamp(mean_(0, j), -lim.acceleration[j], lim.acceleration[j]);
    double v = std::clamp(qd[j] + a * dt, -lim.velocity[j], lim.velocity[j]);
    // Never command a velocity that cannot be stopped before the joint limit.
    const double room_up = std::max(0.0, lim.upper[j] - q[j]),
                 room_down = std::max(0.0, q[j] - lim.lower[j]);
    v = std::clamp(v, -std::sqrt(2 * lim.acceleration[j] * room_down),
                   std::sqrt(2 * lim.acceleration[j] * room_up));
    c->qd[j] = v;
    c->q[j] = std::clamp(q[j] + v * dt, lim.lower[j], lim.upper[j]);
  }
  // Warm start: shift the mean by one step.
  for (int t = 0; t + 1 < options_.horizon; ++t) mean_.row(t) = mean_.row(t + 1);
  mean_.row(options_.horizon - 1).setZero();

  // Safety: never step into an obstacle, nor deeper into one the arm is already in (total
  // penetration depth over the spheres, the measure the rollout cost uses).
  if (!c->q.allFinite() || !c->qd.allFinite() || penetration(c->q) > now_penetration + 1e-9) {
    brake(q, qd, c);
    return ControlStatus::kHold;
  }
  return ControlStatus::kOk;
}

}  // namespace ngpmpc::robot
