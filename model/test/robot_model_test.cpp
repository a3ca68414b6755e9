#include <gtest/gtest.h>

#include <fstream>
#include <random>

#include "ngpmpc/model/robot_model.h"
#include "ngpmpc/model/sphere_fit.h"

namespace ngpmpc::model {
namespace {

const std::filesystem::path kRobots = NGPMPC_ROBOTS_DIR;
const std::filesystem::path kData =
    std::filesystem::path(NGPMPC_SOURCE_DIR) / "robot_client/test/data";

TEST(Panda, ZeroConfigurationMatchesPublishedFlangePose) {
  const RobotModel panda = RobotModel::panda();
  ASSERT_EQ(panda.dof(), 7);
  std::vector<Eigen::Isometry3d> T;
  panda.linkPoses(Eigen::VectorXd::Zero(7), &T);
  const Eigen::Isometry3d& flange = T[panda.linkIndex("panda_link8")];
  // Published: the flange of the Panda at q = 0 is at (0.088, 0, 0.926), pointing down.
  EXPECT_TRUE(flange.translation().isApprox(Eigen::Vector3d(0.088, 0, 0.926), 1e-9));
  EXPECT_NEAR(flange.linear().col(2).z(), -1.0, 1e-12);
  EXPECT_TRUE(panda.tipPose(Eigen::VectorXd::Zero(7))
                  .translation()
                  .isApprox(Eigen::Vector3d(0.088, 0, 0.926 - 0.1034), 1e-9));
  EXPECT_NEAR(panda.limits().velocity[4], 2.61, 1e-12);
  EXPECT_NEAR(panda.limits().acceleration[1], 7.5, 1e-12);
  EXPECT_NEAR(panda.limits().upper[3], -0.0698, 1e-12);
}

TEST(Panda, JacobianMatchesFiniteDifferences) {
  const RobotModel panda = RobotModel::panda();
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1.5, 1.5);
  for (int n = 0; n < 20; ++n) {
    Eigen::VectorXd q(7);
    for (int j = 0; j < 7; ++j) q[j] = u(rng);
    q = panda.clampToLimits(q);
    const Eigen::MatrixXd J = panda.tipJacobian(q);
    const Eigen::Isometry3d T0 = panda.tipPose(q);
    const double h = 1e-6;
    for (int j = 0; j < 7; ++j) {
      Eigen::VectorXd qh = q;
      qh[j] += h;
      const Eigen::Isometry3d T1 = panda.tipPose(qh);
      const Eigen::Vector3d v = (T1.translation() - T0.translation()) / h;
      const Eigen::AngleAxisd w(T1.linear() * T0.linear().transpose());
      EXPECT_LT((J.col(j).head<3>() - v).norm(), 1e-5) << j;
      EXPECT_LT((J.col(j).tail<3>() - w.axis() * w.angle() / h).norm(), 1e-5) << j;
    }
  }
}

TEST(Panda, SpheresCoverEveryCapsuleWithinTheStatedGap) {
  const RobotModel panda = RobotModel::panda();
  const auto capsules = readCapsules(kRobots / "panda/capsules.yaml", {});
  const double gap = 0.008;
  EXPECT_GE(panda.spheres().size(), 20u);
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> u(0, 1);
  for (const Capsule& c : capsules) {
    const int link = panda.linkIndex(c.link);
    ASSERT_GE(link, 0) << c.link;
    const Eigen::Vector3d a = c.axis.unitOrthogonal(), b = c.axis.cross(a);
    for (int n = 0; n < 2000; ++n) {
      // A random point of the capsule's surface (cylinder or end caps).
      const double t = (u(rng) - 0.5) * (c.length_m + 2 * c.radius_m);
      const double phi = 2 * M_PI * u(rng);
      const double tc = std::clamp(t, -0.5 * c.length_m, 0.5 * c.length_m);
      const double rad = std::sqrt(std::max(0.0, c.radius_m * c.radius_m - (t - tc) * (t - tc)));
      const Eigen::Vector3d p =
          c.centre_link + t * c.axis + rad * (std::cos(phi) * a + std::sin(phi) * b);
      bool covered = false;
      for (const CollisionSphere& s : panda.spheres())
        covered = covered || (s.link == link && (p - s.centre_link).norm() <= s.radius_m + 1e-9);
      ASSERT_TRUE(covered) << c.link << " at " << p.transpose();
    }
  }
  // No sphere reaches more than the gap beyond its capsule: centred on the axis, radius r + gap.
  for (const CollisionSphere& s : panda.spheres()) EXPECT_LE(s.radius_m, 0.06 + gap + 1e-9);
}

TEST(RobotModel, ErrorsNameTheFileAndField) {
  const auto dir = std::filesystem::temp_directory_path() / "ngpmpc_robot_test";
  std::filesystem::create_directories(dir);
  auto errorOf = [&](const std::string& yaml) {
    std::ofstream(dir / "r.yaml") << yaml;
    try {
      RobotModel::load(kData / "three_joint.urdf", dir / "r.yaml");
    } catch (const std::runtime_error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  const std::string limits = "acceleration_limits: [5, 5, 5]\njerk_limits: [50, 50, 50]\n";
  EXPECT_NE(errorOf(limits + "spheres: {l2: [[0, 0, 0, 0.05]]}\n").find("tip_link: missing"),
            std::string::npos);
  EXPECT_NE(errorOf("tip_link: nowhere\n" + limits).find("no link \"nowhere\""), std::string::npos);
  EXPECT_NE(
      errorOf("tip_link: tool\nacceleration_limits: [5, 5]\njerk_limits: [1, 1, 1]\nspheres: {}\n")
          .find("acceleration_limits: must be a list of 3"),
      std::string::npos);
  EXPECT_NE(errorOf("tip_link: tool\n" + limits + "spheres: {l2: [[0, 0, 0, -0.05]]}\n")
                .find("spheres.l2[0]"),
            std::string::npos);
  EXPECT_NE(errorOf("tip_link: tool\n" + limits + "spheres: {elbow: [[0, 0, 0, 0.05]]}\n")
                .find("spheres.elbow"),
            std::string::npos);
  std::ofstream(dir / "bad.urdf")
      << "<robot name='x'><link name='a'/><joint name='j' type='revolute'>";
  EXPECT_THROW(RobotModel::load(dir / "bad.urdf", dir / "r.yaml"), std::runtime_error);
  // Not UTF-8 (a lead byte at the very end made tinyxml read past its buffer): refused first.
  std::ofstream(dir / "latin1.urdf") << "<robot name='x'><link name='a\xd0";
  try {
    RobotModel::load(dir / "latin1.urdf", dir / "r.yaml");
    ADD_FAILURE() << "a URDF that is not UTF-8 was parsed";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("not UTF-8 text (byte 29)"), std::string::npos)
        << e.what();
  }
}

TEST(SphereFit, ThreeJointRobotLoadsWithFittedSpheres) {
  const auto capsules = readCapsules(kData / "three_joint_capsules.yaml", {});
  const auto dir = std::filesystem::temp_directory_path() / "ngpmpc_robot_test";
  std::filesystem::create_directories(dir);
  std::ofstream(dir / "three.yaml")
      << "tip_link: tool\nacceleration_limits: [6, 6, 6]\njerk_limits: [60, 60, 60]\n"
      << sphereYaml(capsules, 0.005);
  const RobotModel r = RobotModel::load(kData / "three_joint.urdf", dir / "three.yaml");
  EXPECT_EQ(r.dof(), 3);
  EXPECT_TRUE(r.tipPose(Eigen::Vector3d::Zero())
                  .translation()
                  .isApprox(Eigen::Vector3d(0.55, 0, 0.25), 1e-12));
  EXPECT_GE(r.spheres().size(), 4u);
}

TEST(SphereFit, BoundingCapsuleContainsItsPoints) {
  std::mt19937_64 rng(2);
  std::normal_distribution<double> n;
  std::vector<Eigen::Vector3d> pts;
  for (int i = 0; i < 500; ++i) pts.emplace_back(0.1 * n(rng), 0.02 * n(rng), 0.01 * n(rng));
  const Capsule c = boundingCapsule(pts, "l");
  EXPECT_GT(std::abs(c.axis.x()), 0.95);
  for (const auto& p : pts) {
    const double t =
        std::clamp((p - c.centre_link).dot(c.axis), -0.5 * c.length_m, 0.5 * c.length_m);
    EXPECT_LE((p - (c.centre_link + t * c.axis)).norm(), c.radius_m + 1e-9);
  }
}

}  // namespace
}  // namespace ngpmpc::model
