#pragma once
// A serial robot arm: kinematics from URDF (read with urdfdom), limits, and a collision model
// of spheres per link (YAML). Forward kinematics and Jacobians with Eigen.

#include <Eigen/Geometry>
#include <filesystem>
#include <string>
#include <vector>

namespace ngpmpc::model {

/// One link-fixed collision sphere.
struct CollisionSphere {
  int link = 0;                                           ///< index into RobotModel::linkNames()
  Eigen::Vector3d centre_link = Eigen::Vector3d::Zero();  ///< metres, link frame
  double radius_m = 0.0;
};

struct JointLimits {
  Eigen::VectorXd lower, upper;  ///< rad (or m)
  Eigen::VectorXd velocity;      ///< rad/s
  Eigen::VectorXd acceleration;  ///< rad/s^2
  Eigen::VectorXd jerk;          ///< rad/s^3
};

class RobotModel {
 public:
  /// Reads `urdf` for the chain from its root link to `tip_link` and `config` (YAML: tip_link,
  /// acceleration_limits, jerk_limits, spheres per link). Throws std::runtime_error naming the
  /// file and the field on any problem (missing link, non-serial chain, bad sphere, limits of the
  /// wrong length, non-positive limits).
  static RobotModel load(const std::filesystem::path& urdf, const std::filesystem::path& config);
  /// The bundled Franka Panda (robotsDir()/panda).
  static RobotModel panda();
  /// Where the bundled robots are: $NGPMPC_ROBOTS_DIR when set (an installed copy, a test
  /// guest), else model/robots of the source tree the binary was built from.
  static std::filesystem::path robotsDir();

  int dof() const { return int(joints_.size()); }
  const JointLimits& limits() const { return limits_; }
  const std::vector<std::string>& linkNames() const { return link_names_; }
  const std::vector<std::string>& jointNames() const { return joint_names_; }
  const std::vector<CollisionSphere>& spheres() const { return spheres_; }
  /// Indices of the spheres checked against the environment: all but those that never move
  /// (on the root link, or on the first link centred on a first joint that turns about the
  /// base's vertical axis). Those stand on the mount, where the table under them is no obstacle.
  const std::vector<int>& environmentSpheres() const { return environment_spheres_; }
  /// Sphere index pairs on links at least three apart in the chain (possible self-collisions).
  const std::vector<std::pair<int, int>>& selfCollisionPairs() const { return self_pairs_; }
  /// The same pairs grouped by link pair, with a bounding sphere per link (link frame) so that
  /// a check can skip link pairs whose bounds are apart.
  struct SelfCollisionGroup {
    int link_a, link_b;
    Eigen::Vector3d centre_a, centre_b;
    double radius_a, radius_b;
    std::vector<std::pair<int, int>> pairs;
  };
  const std::vector<SelfCollisionGroup>& selfCollisionGroups() const { return self_groups_; }
  int linkCount() const { return int(link_names_.size()); }

  /// Pose of every link in the base frame (`T_base_link`, size linkCount()); the last is the tip.
  void linkPoses(const Eigen::VectorXd& q, std::vector<Eigen::Isometry3d>* T_base_link) const;
  Eigen::Isometry3d tipPose(const Eigen::VectorXd& q) const;
  /// Geometric Jacobian of the tip in the base frame: rows 0-2 linear, 3-5 angular velocity.
  Eigen::MatrixXd tipJacobian(const Eigen::VectorXd& q) const;
  /// Sphere centres in the base frame (size spheres().size()).
  void sphereCentres(const std::vector<Eigen::Isometry3d>& T_base_link,
                     std::vector<Eigen::Vector3d>* centres) const;
  bool withinLimits(const Eigen::VectorXd& q, double tolerance = 1e-9) const;
  Eigen::VectorXd clampToLimits(const Eigen::VectorXd& q) const;

  /// Replaces the collision model (for fitted spheres); recomputes the self-collision pairs.
  void setSpheres(std::vector<CollisionSphere> spheres);
  int linkIndex(const std::string& name) const;

 private:
  struct Joint {
    Eigen::Isometry3d T_parent_joint;  ///< origin of the joint in its parent link frame
    Eigen::Vector3d axis;              ///< unit, joint frame
    bool prismatic = false;
    bool axis_is_z = false;
    int child_link = 0;
  };
  // A link's pose = pose of the last moving joint's child * fixed offset.
  std::vector<Joint> joints_;
  std::vector<int> link_parent_joint_;          // -1 for the root
  std::vector<Eigen::Isometry3d> link_offset_;  // from its parent joint's child frame
  std::vector<std::string> link_names_, joint_names_;
  JointLimits limits_;
  std::vector<CollisionSphere> spheres_;
  std::vector<std::pair<int, int>> self_pairs_;
  std::vector<int> environment_spheres_;
  std::vector<SelfCollisionGroup> self_groups_;
  std::vector<int> link_depth_;
};

}  // namespace ngpmpc::model
