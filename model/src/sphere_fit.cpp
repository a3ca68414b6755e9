#include "ngpmpc/model/sphere_fit.h"

#include <yaml-cpp/yaml.h>

#include <Eigen/Eigenvalues>
#include <cmath>
#include <map>
#include <sstream>
#include <stdexcept>

namespace ngpmpc::model {

std::vector<Eigen::Vector4d> fitCapsule(const Capsule& c, double gap) {
  if (!(gap > 0)) throw std::invalid_argument("max gap must be > 0");
  const double R = c.radius_m + gap;
  // A point of the capsule's surface halfway between two centres s apart is at distance
  // sqrt(r^2 + (s/2)^2) from both: covered while that is <= R.
  const double spacing = 2.0 * std::sqrt(R * R - c.radius_m * c.radius_m);
  const int n = c.length_m > 0 ? int(std::ceil(c.length_m / spacing - 1e-12)) + 1 : 1;
  std::vector<Eigen::Vector4d> spheres;
  for (int i = 0; i < n; ++i) {
    const double t = n == 1 ? 0.0 : -0.5 * c.length_m + c.length_m * i / (n - 1);
    const Eigen::Vector3d p = c.centre_link + t * c.axis.normalized();
    spheres.emplace_back(p.x(), p.y(), p.z(), R);
  }
  return spheres;
}

Capsule boundingCapsule(const std::vector<Eigen::Vector3d>& points, const std::string& link) {
  if (points.size() < 2) throw std::invalid_argument("bounding capsule needs at least 2 points");
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : points) mean += p;
  mean /= double(points.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& p : points) cov += (p - mean) * (p - mean).transpose();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
  const Eigen::Vector3d axis = eig.eigenvectors().col(2).normalized();
  double r = 0, lo = 1e9, hi = -1e9;
  for (const auto& p : points) {
    const double t = (p - mean).dot(axis);
    r = std::max(r, ((p - mean) - t * axis).norm());
  }
  // The segment must reach far enough that the end caps (radius r) still cover every point.
  for (const auto& p : points) {
    const double t = (p - mean).dot(axis);
    const double radial = ((p - mean) - t * axis).norm();
    const double reach = std::sqrt(std::max(0.0, r * r - radial * radial));
    lo = std::min(lo, t + reach);
    hi = std::max(hi, t - reach);
  }
  if (hi < lo) hi = lo = 0.5 * (hi + lo);
  Capsule c;
  c.link = link;
  c.axis = axis;
  c.radius_m = r;
  c.length_m = hi - lo;
  c.centre_link = mean + 0.5 * (lo + hi) * axis;
  return c;
}

std::vector<Capsule> readCapsules(
    const std::filesystem::path& yaml,
    const std::function<std::vector<Eigen::Vector3d>(const std::filesystem::path&, double)>&
        load_mesh) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(yaml.string());
  } catch (const YAML::Exception& e) {
    throw std::runtime_error(yaml.string() + ": cannot read YAML: " + e.what());
  }
  if (!root["capsules"] || !root["capsules"].IsSequence())
    throw std::runtime_error(yaml.string() + ": capsules: must be a list");
  std::vector<Capsule> out;
  for (size_t i = 0; i < root["capsules"].size(); ++i) {
    const YAML::Node e = root["capsules"][i];
    const std::string where = yaml.string() + ": capsules[" + std::to_string(i) + "]";
    if (!e["link"]) throw std::runtime_error(where + ".link: missing required field");
    if (e["mesh"]) {
      const double scale = e["scale"] ? e["scale"].as<double>() : 1.0;
      out.push_back(
          boundingCapsule(load_mesh(yaml.parent_path() / e["mesh"].as<std::string>(), scale),
                          e["link"].as<std::string>()));
      continue;
    }
    Capsule c;
    c.link = e["link"].as<std::string>();
    for (const char* key : {"centre", "axis", "radius", "length"})
      if (!e[key]) throw std::runtime_error(where + "." + key + ": missing required field");
    for (int a = 0; a < 3; ++a) {
      c.centre_link[a] = e["centre"][a].as<double>();
      c.axis[a] = e["axis"][a].as<double>();
    }
    c.radius_m = e["radius"].as<double>();
    c.length_m = e["length"].as<double>();
    if (!(c.radius_m > 0)) throw std::runtime_error(where + ".radius: must be > 0");
    if (!(c.length_m >= 0)) throw std::runtime_error(where + ".length: must be >= 0");
    if (!(c.axis.norm() > 0)) throw std::runtime_error(where + ".axis: must not be zero");
    c.axis.normalize();
    out.push_back(c);
  }
  return out;
}

std::string sphereYaml(const std::vector<Capsule>& capsules, double gap) {
  std::map<std::string, std::vector<Eigen::Vector4d>> by_link;
  std::vector<std::string> order;
  for (const Capsule& c : capsules) {
    if (!by_link.count(c.link)) order.push_back(c.link);
    for (const auto& s : fitCapsule(c, gap)) by_link[c.link].push_back(s);
  }
  std::ostringstream y;
  y.precision(6);
  y << "# Fitted by `ngpmpc fit-spheres` with a maximum gap of " << gap * 1000 << " mm.\n";
  y << "spheres:\n";
  for (const std::string& link : order) {
    y << "  " << link << ":\n";
    for (const auto& s : by_link[link])
      y << "    - [" << s[0] << ", " << s[1] << ", " << s[2] << ", " << s[3] << "]\n";
  }
  return y.str();
}

}  // namespace ngpmpc::model
