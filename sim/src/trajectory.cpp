#include "ngpmpc/sim/trajectory.h"

#include <cmath>
#include <random>
#include <stdexcept>

#include "ngpmpc/common/camera.h"

namespace ngpmpc::sim {

namespace {
Eigen::Vector3d workspaceTarget(const Scene& scene) {
  Eigen::Vector3d c = 0.5 * (scene.workspace_min + scene.workspace_max);
  c.z() = scene.table.top_z + 0.05;
  return c;
}
}  // namespace

std::vector<Eigen::Isometry3d> wristTrajectory(const Scene& scene,
                                               const WristTrajectoryOptions& o) {
  std::mt19937_64 rng(o.seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const Eigen::Vector3d centre = workspaceTarget(scene);
  const Eigen::Vector3d half = 0.5 * (scene.workspace_max - scene.workspace_min);
  const Eigen::Vector3d shoulder(0, 0, 0.333);
  std::vector<Eigen::Isometry3d> poses;
  const double golden = M_PI * (3.0 - std::sqrt(5.0));
  for (int n = 0, tries = 0; int(poses.size()) < o.views; ++n) {
    if (++tries > 100 * o.views + 1000)
      throw std::runtime_error("wrist trajectory: too few reachable views (check max_reach_m)");
    // Stratified directions: a golden-angle spiral in azimuth, uniform in sin(elevation).
    const double s0 = std::sin(o.min_elevation_deg * M_PI / 180);
    const double s1 = std::sin(o.max_elevation_deg * M_PI / 180);
    const double elevation = std::asin(s0 + (s1 - s0) * u01(rng));
    const double azimuth = n * golden + 0.3 * (u01(rng) - 0.5);
    const double distance = o.min_distance_m + (o.max_distance_m - o.min_distance_m) * u01(rng);
    const Eigen::Vector3d target =
        centre + Eigen::Vector3d((u01(rng) - 0.5) * 1.2 * half.x(),
                                 (u01(rng) - 0.5) * 1.2 * half.y(), (u01(rng) - 0.5) * 0.05);
    const Eigen::Vector3d eye =
        target + distance * Eigen::Vector3d(std::cos(elevation) * std::cos(azimuth),
                                            std::cos(elevation) * std::sin(azimuth),
                                            std::sin(elevation));
    if ((eye - shoulder).norm() > o.max_reach_m) continue;
    Eigen::Isometry3d T = lookAt(eye, target);
    const double roll = (2 * u01(rng) - 1) * o.max_roll_deg * M_PI / 180;
    T.linear() = T.linear() * Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    poses.push_back(T);
  }
  return poses;
}

std::vector<Eigen::Isometry3d> orbitTrajectory(const Scene& scene, int views, double distance_m,
                                               double elevation_deg) {
  const Eigen::Vector3d centre = workspaceTarget(scene);
  const double e = elevation_deg * M_PI / 180;
  std::vector<Eigen::Isometry3d> poses;
  for (int n = 0; n < views; ++n) {
    const double a = 2 * M_PI * n / views;
    const Eigen::Vector3d eye =
        centre + distance_m * Eigen::Vector3d(std::cos(e) * std::cos(a), std::cos(e) * std::sin(a),
                                              std::sin(e));
    poses.push_back(lookAt(eye, centre));
  }
  return poses;
}

}  // namespace ngpmpc::sim
