#pragma once
// Sampling-based model predictive control (MPPI) in the spirit of STORM: joint-acceleration
// rollouts over a horizon, smooth sampled noise, warm start by shifting, and costs for the goal
// pose, ESDF collision of every robot sphere with a buffer, self-collision, joint position,
// velocity and acceleration limits, a stopping term and smoothness. Written here because none
// of the project's libraries offers a sampling MPC.
//
// Real-time contract: after construction `step` allocates nothing and throws nothing; it returns
// a status, and every command it returns is finite and within the joint limits.

#include <Eigen/Geometry>
#include <cstdint>
#include <vector>

#include "ngpmpc/model/robot_model.h"
#include "ngpmpc/robot/esdf_map.h"

namespace ngpmpc::robot {

struct MppiOptions {
  int particles = 500;  ///< STORM's default
  int horizon = 30;     ///< steps of dt_s
  double dt_s = 0.02;   ///< 50 Hz
  int knots = 6;        ///< noise knots over the horizon, linearly interpolated (smooth noise)
  double noise_fraction = 0.12;  ///< noise sigma as a share of each joint's acceleration limit
  double noise_radius_m =
      0.1;  ///< within this of the goal the noise shrinks in proportion (down to 2 %)
  double buffer_m = 0.01;      ///< clearance kept from obstacles by every sphere
  double w_position = 25.0;    ///< per metre of TCP position error
  double w_orientation = 3.0;  ///< per unit of (1 - cos) of the TCP rotation error
  double w_collision = 300.0;  ///< per metre inside the buffer (1 cm costs as 12 cm of goal error)
  double w_penetration = 1e4;  ///< extra per step with a sphere inside an obstacle
  double w_depth = 1e5;        ///< per metre of depth inside an obstacle
  double w_limits = 1000.0;    ///< per rad beyond the position limits (less a margin)
  double w_velocity = 100.0;   ///< per rad/s beyond the velocity limits
  double w_stop = 200.0;       ///< per rad of braking distance beyond the room to a limit
  double w_smooth = 0.02;      ///< per (a / a_max)^2
  double w_joint = 8.0;        ///< per rad from the goal's joint-space hint, when one is given
  double w_damping = 0.5;      ///< per (rad/s)^2 at every step: damps drift along the null space
  double w_terminal_velocity =
      10.0;                      ///< per (rad/s)^2 left at the end of the horizon: arrive at rest
  double terminal_factor = 5.0;  ///< goal terms at the last step count this many times
  double temperature = 0.05;     ///< softmax temperature, relative to the cost spread
  uint64_t seed = 1;
  /// Empty when valid, else the field and its limit.
  std::string validate() const;
};

enum class ControlStatus {
  kOk,          ///< moving towards the goal
  kHold,        ///< holding: the command would have entered an obstacle, or no goal is set
  kMapInvalid,  ///< the ESDF is empty or not finite: holding
};

struct JointCommand {
  Eigen::VectorXd q;   ///< position command (rad), within limits
  Eigen::VectorXd qd;  ///< velocity feed-forward (rad/s), within limits
};

class MppiController {
 public:
  /// Throws std::invalid_argument if `options` is invalid. Keeps references to model and map.
  MppiController(const model::RobotModel& model, const EsdfMap& map,
                 const MppiOptions& options = {});

  /// The tool pose to reach. `q_hint`, if given, is a configuration that reaches it (from IK):
  /// the rollouts are then also drawn towards it in joint space, which keeps long reaches from
  /// stalling in a local minimum of the task-space cost.
  void setGoal(const Eigen::Isometry3d& T_base_goal, const Eigen::VectorXd* q_hint = nullptr);
  void clearGoal() { has_goal_ = false; }
  /// Forgets the warm start (for a new motion).
  void reset();

  /// One control period from the measured state; writes a safe command into `command`
  /// (which must be sized dof()). No allocation, no exception.
  ControlStatus step(const Eigen::VectorXd& q, const Eigen::VectorXd& qd, JointCommand* command);

  /// Smallest clearance at `q` (metres): of any sphere from obstacles by the map, and between
  /// the spheres of links that can collide with each other.
  double clearance(const Eigen::VectorXd& q) const { return clearance(q, 0.0); }
  /// The same with the gaps between the arm's own spheres counted `self_offset_m` larger: a
  /// planner that keeps a buffer from the map (against its errors) need not keep it from the
  /// arm's own body, which is known exactly (the controller only keeps those gaps open).
  double clearance(const Eigen::VectorXd& q, double self_offset_m) const;
  /// Total depth (metres) of the spheres inside obstacles at `q`, by the map. No allocation.
  double penetration(const Eigen::VectorXd& q);
  double lastBestCost() const { return last_best_cost_; }
  const MppiOptions& options() const { return options_; }

 private:
  double rollout(int k, const Eigen::VectorXd& q0, const Eigen::VectorXd& qd0, int thread_slot);
  double collisionCost(const std::vector<Eigen::Isometry3d>& poses, bool self,
                       bool* penetrates) const;
  void sampleNoise(int particle);
  double penetrationOf(const std::vector<Eigen::Isometry3d>& poses) const;
  void brake(const Eigen::VectorXd& q, const Eigen::VectorXd& qd, JointCommand* command) const;

  const model::RobotModel& model_;
  const EsdfMap& map_;
  MppiOptions options_;
  int n_;
  Eigen::Isometry3d goal_ = Eigen::Isometry3d::Identity();
  bool has_goal_ = false;
  bool has_hint_ = false;
  Eigen::VectorXd q_hint_;
  uint64_t step_count_ = 0;
  double last_best_cost_ = 0;
  double noise_scale_ = 1.0;
  Eigen::MatrixXd mean_;                // horizon x n
  std::vector<Eigen::MatrixXd> noise_;  // per particle, horizon x n
  std::vector<double> costs_, weights_, sorted_;
  // Per-thread scratch (FK poses, sphere centres, state), sized for the worker slots.
  struct Scratch {
    std::vector<Eigen::Isometry3d> poses;
    Eigen::VectorXd q, qd, a;
  };
  std::vector<Scratch> scratch_;
  Scratch main_scratch_;
};

}  // namespace ngpmpc::robot
