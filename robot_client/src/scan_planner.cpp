#include "ngpmpc/robot/scan_planner.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "ngpmpc/model/ik.h"

namespace ngpmpc::robot {

Eigen::Isometry3d ScanPlanOptions::defaultHandEye() {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = Eigen::Vector3d(0.05, 0.0, -0.05);
  return T;
}

std::string ScanPlanOptions::validate() const {
  if (std::string e = intrinsics.validate(); !e.empty()) return "intrinsics: " + e;
  if (azimuths < 1 || azimuths > 360)
    return "azimuths must be within [1, 360], got " + std::to_string(azimuths);
  if (edge_views < 0 || edge_views > 64) return "edge_views must be in [0, 64]";
  if (!(edge_share >= 0) || edge_share > 1) return "edge_share must be in [0, 1]";
  if (!(edge_elevation_deg > 0) || edge_elevation_deg > 90)
    return "edge_elevation_deg must be within (0, 90]";
  if (!(edge_distance_m > 0) || edge_distance_m > 2) return "edge_distance_m must be in (0, 2]";
  for (double e : corner_elevations_deg)
    if (!(e > 0 && e <= 90))
      return "corner_elevations_deg must be within (0, 90], got " + std::to_string(e);
  if (!(corner_distance_m > 0) || corner_distance_m > 2)
    return "corner_distance_m must be in (0, 2]";
  if (near_side_views < 0 || near_side_views > 64)
    return "near_side_views must be in [0, 64], got " + std::to_string(near_side_views);
  for (double e : near_side_elevations_deg)
    if (!(e > 0 && e <= 90))
      return "near_side_elevations_deg must be within (0, 90], got " + std::to_string(e);
  if (!(near_side_distance_m > 0) || near_side_distance_m > 2)
    return "near_side_distance_m must be in (0, 2]";
  if (elevations_deg.empty() || distances_m.empty() || rolls_deg.empty())
    return "elevations_deg, distances_m and rolls_deg must not be empty";
  for (double e : elevations_deg)
    if (!(e > 0 && e <= 90))
      return "elevations_deg must be within (0, 90], got " + std::to_string(e);
  for (double d : distances_m)
    if (!(d >= 0.1 && d <= 2.0))
      return "distances_m must be within [0.1, 2] m, got " + std::to_string(d);
  if (!(min_depth_m > 0 && max_depth_m > min_depth_m))
    return "depth range must have 0 < min_depth_m < max_depth_m";
  if (!(buffer_m >= 0 && buffer_m <= 0.2))
    return "buffer_m must be within [0, 0.2] m, got " + std::to_string(buffer_m);
  if (!(cell_m >= 0.005 && cell_m <= 0.2))
    return "cell_m must be within [0.005, 0.2] m, got " + std::to_string(cell_m);
  if (min_views_per_cell < 1) return "min_views_per_cell must be at least 1";
  return {};
}

double priorClearance(const model::RobotModel& model, const Eigen::AlignedBox3d& workspace,
                      double table_top_z, const Eigen::VectorXd& q) {
  std::vector<Eigen::Isometry3d> poses;
  std::vector<Eigen::Vector3d> centres;
  model.linkPoses(q, &poses);
  model.sphereCentres(poses, &centres);
  double best = std::numeric_limits<double>::infinity();
  for (int s : model.environmentSpheres()) {
    const Eigen::Vector3d& c = centres[s];
    const double r = model.spheres()[s].radius_m;
    const double to_box = workspace.contains(c) ? -0.0 : workspace.exteriorDistance(c);
    best = std::min({best, to_box - r, c.z() - table_top_z - r});
  }
  return best;
}

double scanCoverage(const std::vector<ScanView>& views, const Eigen::AlignedBox3d& ws,
                    const ScanPlanOptions& o) {
  const Eigen::Vector3d size = ws.sizes();
  const int nx = std::max(1, int(std::lround(size.x() / o.cell_m)));
  const int ny = std::max(1, int(std::lround(size.y() / o.cell_m)));
  const int nz = std::max(1, int(std::lround(size.z() / o.cell_m)));
  std::vector<Eigen::Isometry3d> T_camera_base;
  for (const ScanView& v : views) T_camera_base.push_back(v.T_base_camera.inverse());
  int64_t covered = 0;
  for (int i = 0; i < nx; ++i)
    for (int j = 0; j < ny; ++j)
      for (int k = 0; k < nz; ++k) {
        const Eigen::Vector3d p =
            ws.min() + Eigen::Vector3d((i + 0.5) * size.x() / nx, (j + 0.5) * size.y() / ny,
                                       (k + 0.5) * size.z() / nz);
        int seen = 0;
        for (const Eigen::Isometry3d& T : T_camera_base) {
          const Eigen::Vector3d pc = T * p;
          if (pc.z() < o.min_depth_m || pc.z() > o.max_depth_m) continue;
          const Eigen::Vector2d px = o.intrinsics.project(pc);
          if (px.x() >= 0 && px.y() >= 0 && px.x() < o.intrinsics.width &&
              px.y() < o.intrinsics.height && ++seen >= o.min_views_per_cell)
            break;
        }
        covered += seen >= o.min_views_per_cell;
      }
  return double(covered) / double(int64_t(nx) * ny * nz);
}

ScanPlan planScan(const model::RobotModel& model, const Eigen::AlignedBox3d& ws, double table_top_z,
                  const Eigen::VectorXd& q_start, const ScanPlanOptions& o) {
  if (std::string e = o.validate(); !e.empty()) throw std::invalid_argument("scan plan: " + e);
  if (ws.isEmpty() || !(ws.sizes().array() > 0).all())
    throw std::invalid_argument("scan plan: the workspace box is empty");
  if (q_start.size() != model.dof())
    throw std::invalid_argument("scan plan: q_start has " + std::to_string(q_start.size()) +
                                " values, the robot " + std::to_string(model.dof()) + " joints");
  const Eigen::Vector3d target(ws.center().x(), ws.center().y(),
                               ws.min().z() + 0.3 * ws.sizes().z());
  const Eigen::Isometry3d T_camera_tcp = o.T_tcp_camera.inverse();
  ScanPlan plan;
  std::vector<ScanView> found;
  uint64_t ik_seed = o.seed;
  auto tryView = [&](const Eigen::Vector3d& eye, const Eigen::Vector3d& look) {
    ++plan.candidates;
    for (double roll : o.rolls_deg) {
      Eigen::Isometry3d T_cam = lookAt(eye, look);
      T_cam.linear() =
          T_cam.linear() *
          Eigen::AngleAxisd(roll * M_PI / 180, Eigen::Vector3d::UnitZ()).toRotationMatrix();
      const Eigen::Isometry3d T_tcp = T_cam * T_camera_tcp;
      model::IkOptions ik;
      ik.seed = ik_seed++;
      ik.restarts = 6;
      const auto q = model::solveIk(model, T_tcp, q_start, ik, [&](const Eigen::VectorXd& c) {
        return priorClearance(model, ws, table_top_z, c) >= o.buffer_m;
      });
      if (q) {
        found.push_back({T_cam, T_tcp, *q});
        return;
      }
    }
    ++plan.unreachable;
  };
  for (double d : o.distances_m)
    for (double elevation : o.elevations_deg)
      for (int a = 0; a < o.azimuths; ++a) {
        const double el = elevation * M_PI / 180;
        // The rings at 80+ degrees bunch up: fewer azimuths there.
        const int ring = std::max(1, int(std::lround(o.azimuths * std::cos(el) * 1.5)));
        if (a >= std::min(o.azimuths, ring)) continue;
        const double az = 2 * M_PI * (a + 0.5 * (elevation / 15.0)) / std::min(o.azimuths, ring);
        tryView(target + d * Eigen::Vector3d(std::cos(el) * std::cos(az),
                                             std::cos(el) * std::sin(az), std::sin(el)),
                target);
      }
  // Views of the workspace's border: from the centre's views the edges are seen only at the
  // image's border and past the objects, and space no camera saw counts as occupied.
  if (o.edge_views > 0) {
    const double el = o.edge_elevation_deg * M_PI / 180;
    const Eigen::Vector2d half = 0.5 * ws.sizes().head<2>();
    for (int a = 0; a < o.edge_views; ++a) {
      const double az = 2 * M_PI * (a + 0.5) / o.edge_views;
      const Eigen::Vector3d look =
          target +
          o.edge_share * Eigen::Vector3d(half.x() * std::cos(az), half.y() * std::sin(az), 0.0);
      tryView(look + o.edge_distance_m * Eigen::Vector3d(std::cos(el) * std::cos(az),
                                                         std::cos(el) * std::sin(az), std::sin(el)),
              look);
    }
  }
  // Views of the upper corners, each from above the workspace's inside on the diagonal.
  for (int c = 0; c < 4; ++c) {
    const double inset = 0.02;
    const Eigen::Vector3d corner((c & 1) ? ws.max().x() - inset : ws.min().x() + inset,
                                 (c & 2) ? ws.max().y() - inset : ws.min().y() + inset,
                                 ws.min().z() + 0.7 * ws.sizes().z());
    const Eigen::Vector2d inward = (target.head<2>() - corner.head<2>()).normalized();
    for (double elevation : o.corner_elevations_deg) {
      const double el = elevation * M_PI / 180;
      tryView(
          corner + o.corner_distance_m * Eigen::Vector3d(std::cos(el) * inward.x(),
                                                         std::cos(el) * inward.y(), std::sin(el)),
          corner);
    }
  }
  // Views of the side nearest the base (of the four, the one whose edge line passes closest to
  // the base's origin), from the inside, looking back at points spread along it.
  if (o.near_side_views > 0) {
    const double dist[4] = {std::abs(ws.min().x()), std::abs(ws.max().x()), std::abs(ws.min().y()),
                            std::abs(ws.max().y())};
    const int side = int(std::min_element(dist, dist + 4) - dist);
    const int along = side < 2 ? 1 : 0, across = 1 - along;
    Eigen::Vector2d inward = Eigen::Vector2d::Zero();
    inward[across] = (side % 2 == 0) ? 1.0 : -1.0;
    const double inset = 0.03;
    for (int n = 0; n < o.near_side_views; ++n) {
      Eigen::Vector3d look;
      look[across] = (side % 2 == 0 ? ws.min()[across] : ws.max()[across]) + inward[across] * inset;
      look[along] = ws.min()[along] + (n + 0.5) / o.near_side_views * ws.sizes()[along];
      look.z() = target.z();
      for (double elevation : o.near_side_elevations_deg) {
        const double el = elevation * M_PI / 180;
        tryView(look + o.near_side_distance_m * Eigen::Vector3d(std::cos(el) * inward.x(),
                                                                std::cos(el) * inward.y(),
                                                                std::sin(el)),
                look);
      }
    }
  }
  // A short tour: nearest neighbour in joint space from the start.
  Eigen::VectorXd at = q_start;
  std::vector<bool> used(found.size(), false);
  for (size_t n = 0; n < found.size(); ++n) {
    size_t best = 0;
    double best_d = std::numeric_limits<double>::infinity();
    for (size_t i = 0; i < found.size(); ++i)
      if (!used[i] && (found[i].q - at).norm() < best_d) {
        best_d = (found[i].q - at).norm();
        best = i;
      }
    used[best] = true;
    plan.views.push_back(found[best]);
    at = found[best].q;
  }
  plan.coverage = scanCoverage(plan.views, ws, o);
  return plan;
}

}  // namespace ngpmpc::robot
