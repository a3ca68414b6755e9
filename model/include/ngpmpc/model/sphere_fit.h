#pragma once
// Fitting collision spheres to link geometry, so that a user can bring their own robot.

#include <filesystem>
#include <functional>
#include <vector>

#include "ngpmpc/model/robot_model.h"

namespace ngpmpc::model {

/// A capsule in a link frame: the points within `radius_m` of the segment of `length_m` centred
/// at `centre_link` along `axis` (unit).
struct Capsule {
  std::string link;
  Eigen::Vector3d centre_link = Eigen::Vector3d::Zero();
  Eigen::Vector3d axis = Eigen::Vector3d::UnitZ();
  double radius_m = 0.0, length_m = 0.0;
};

/// Spheres centred on the capsule's axis that cover the whole capsule and reach at most
/// `max_gap_m` beyond it: radius r + gap, spaced so that neighbours overlap exactly enough.
std::vector<Eigen::Vector4d> fitCapsule(const Capsule& capsule, double max_gap_m);

/// The smallest axis-aligned-to-principal-directions capsule around `points` (a link mesh's
/// vertices): axis along the largest principal direction, radius the largest distance to it.
Capsule boundingCapsule(const std::vector<Eigen::Vector3d>& points, const std::string& link);

/// Reads `capsules:` entries ({link, centre, axis, radius, length} or {link, mesh, scale} with a
/// mesh path relative to the file, through `load_mesh`). Throws naming the entry on bad input.
std::vector<Capsule> readCapsules(
    const std::filesystem::path& yaml,
    const std::function<std::vector<Eigen::Vector3d>(const std::filesystem::path&, double)>&
        load_mesh);

/// Writes a `spheres:` YAML block (link name -> [[x, y, z, r], ...]) for `capsules`.
std::string sphereYaml(const std::vector<Capsule>& capsules, double max_gap_m);

}  // namespace ngpmpc::model
