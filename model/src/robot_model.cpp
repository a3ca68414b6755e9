#include "ngpmpc/model/robot_model.h"

#include <yaml-cpp/yaml.h>

#include <urdf_parser/urdf_parser.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace ngpmpc::model {
namespace {

[[noreturn]] void fail(const std::filesystem::path& file, const std::string& what) {
  throw std::runtime_error(file.string() + ": " + what);
}

Eigen::Isometry3d toEigen(const urdf::Pose& p) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  double x, y, z, w;
  p.rotation.getQuaternion(x, y, z, w);
  T.linear() = Eigen::Quaterniond(w, x, y, z).normalized().toRotationMatrix();
  T.translation() = Eigen::Vector3d(p.position.x, p.position.y, p.position.z);
  return T;
}

Eigen::VectorXd readVector(const YAML::Node& node, const std::string& key, int n,
                           const std::filesystem::path& file) {
  if (!node[key]) fail(file, key + ": missing required field");
  if (!node[key].IsSequence() || int(node[key].size()) != n)
    fail(file, key + ": must be a list of " + std::to_string(n) + " numbers (one per joint)");
  Eigen::VectorXd v(n);
  for (int i = 0; i < n; ++i) {
    v[i] = node[key][i].as<double>();
    if (!(v[i] > 0) || !std::isfinite(v[i]))
      fail(file, key + "[" + std::to_string(i) + "]: must be finite and > 0");
  }
  return v;
}

// The offset of the first byte that does not begin or continue a well-formed UTF-8 sequence
// (RFC 3629: no overlong forms, no surrogates, nothing above U+10FFFF), or npos.
size_t firstInvalidUtf8(const std::string& text) {
  const auto* s = reinterpret_cast<const unsigned char*>(text.data());
  const size_t n = text.size();
  for (size_t i = 0; i < n;) {
    const unsigned c = s[i];
    size_t len = 0;
    unsigned lo = 0x80, hi = 0xbf;  // the allowed range of the second byte
    if (c < 0x80) {
      len = 1;
    } else if (c >= 0xc2 && c <= 0xdf) {
      len = 2;
    } else if (c >= 0xe0 && c <= 0xef) {
      len = 3;
      if (c == 0xe0) lo = 0xa0;
      if (c == 0xed) hi = 0x9f;
    } else if (c >= 0xf0 && c <= 0xf4) {
      len = 4;
      if (c == 0xf0) lo = 0x90;
      if (c == 0xf4) hi = 0x8f;
    } else {
      return i;
    }
    if (i + len > n) return i;
    for (size_t k = 1; k < len; ++k) {
      const unsigned b = s[i + k];
      if (b < (k == 1 ? lo : 0x80u) || b > (k == 1 ? hi : 0xbfu)) return i;
    }
    i += len;
  }
  return std::string::npos;
}

}  // namespace

std::filesystem::path RobotModel::robotsDir() {
  const char* env = std::getenv("NGPMPC_ROBOTS_DIR");
  return env && *env ? std::filesystem::path(env) : std::filesystem::path(NGPMPC_ROBOTS_DIR);
}

RobotModel RobotModel::panda() {
  const std::filesystem::path dir = robotsDir() / "panda";
  return load(dir / "panda.urdf", dir / "panda.yaml");
}

RobotModel RobotModel::load(const std::filesystem::path& urdf_path,
                            const std::filesystem::path& config_path) {
  std::ifstream in(urdf_path);
  if (!in) fail(urdf_path, "cannot open URDF");
  std::stringstream text;
  text << in.rdbuf();
  // urdfdom parses with tinyxml 2.6, which steps over a UTF-8 sequence by its lead byte: a lead
  // byte at the end of the text makes it read past the buffer (found by the fuzzer under
  // AddressSanitizer). Text that is not UTF-8 is refused before it gets there.
  const std::string urdf_text = text.str();
  if (const size_t bad = firstInvalidUtf8(urdf_text); bad != std::string::npos)
    fail(urdf_path, "not UTF-8 text (byte " + std::to_string(bad) + ")");
  const urdf::ModelInterfaceSharedPtr model = urdf::parseURDF(urdf_text);
  if (!model) fail(urdf_path, "not a valid URDF (urdfdom could not parse it)");
  YAML::Node config;
  try {
    config = YAML::LoadFile(config_path.string());
  } catch (const YAML::Exception& e) {
    fail(config_path, std::string("cannot read YAML: ") + e.what());
  }
  if (!config["tip_link"]) fail(config_path, "tip_link: missing required field");
  const std::string tip = config["tip_link"].as<std::string>();
  urdf::LinkConstSharedPtr link = model->getLink(tip);
  if (!link) fail(config_path, "tip_link: no link \"" + tip + "\" in " + urdf_path.string());

  // Walk from the tip to the root, then build the chain root first.
  // A joint whose child is an ancestor of its parent makes the parent links a loop (urdfdom
  // does not refuse it): a chain longer than the model's links is one (found by the fuzzer).
  std::vector<urdf::LinkConstSharedPtr> chain;
  for (; link; link = link->getParent()) {
    chain.push_back(link);
    if (chain.size() > model->links_.size())
      fail(urdf_path, "the links from \"" + tip + "\" towards the root form a loop");
  }
  std::reverse(chain.begin(), chain.end());

  RobotModel r;
  Eigen::Isometry3d offset = Eigen::Isometry3d::Identity();
  int last_joint = -1;
  std::vector<double> lower, upper, velocity;
  for (size_t i = 0; i < chain.size(); ++i) {
    if (i > 0) {
      const urdf::JointConstSharedPtr j = chain[i]->parent_joint;
      const Eigen::Isometry3d origin = toEigen(j->parent_to_joint_origin_transform);
      if (j->type == urdf::Joint::FIXED) {
        offset = offset * origin;
      } else if (j->type == urdf::Joint::REVOLUTE || j->type == urdf::Joint::PRISMATIC) {
        if (!j->limits) fail(urdf_path, "joint " + j->name + ": <limit> is required");
        if (!(j->limits->upper > j->limits->lower))
          fail(urdf_path, "joint " + j->name + ": upper limit must be > lower limit");
        if (!(j->limits->velocity > 0))
          fail(urdf_path, "joint " + j->name + ": velocity limit must be > 0");
        Joint joint;
        joint.T_parent_joint = offset * origin;
        joint.axis = Eigen::Vector3d(j->axis.x, j->axis.y, j->axis.z).normalized();
        joint.prismatic = j->type == urdf::Joint::PRISMATIC;
        joint.axis_is_z = (joint.axis - Eigen::Vector3d::UnitZ()).norm() < 1e-12;
        joint.child_link = int(i);
        r.joints_.push_back(joint);
        r.joint_names_.push_back(j->name);
        lower.push_back(j->limits->lower);
        upper.push_back(j->limits->upper);
        velocity.push_back(j->limits->velocity);
        offset = Eigen::Isometry3d::Identity();
        last_joint = int(r.joints_.size()) - 1;
      } else {
        fail(urdf_path,
             "joint " + j->name + ": only revolute, prismatic and fixed joints are supported");
      }
    }
    r.link_names_.push_back(chain[i]->name);
    r.link_parent_joint_.push_back(last_joint);
    r.link_offset_.push_back(offset);
    r.link_depth_.push_back(int(i));
  }
  if (r.joints_.empty()) fail(urdf_path, "the chain to " + tip + " has no moving joint");
  const int n = r.dof();
  r.limits_.lower = Eigen::Map<Eigen::VectorXd>(lower.data(), n);
  r.limits_.upper = Eigen::Map<Eigen::VectorXd>(upper.data(), n);
  r.limits_.velocity = Eigen::Map<Eigen::VectorXd>(velocity.data(), n);
  r.limits_.acceleration = readVector(config, "acceleration_limits", n, config_path);
  r.limits_.jerk = readVector(config, "jerk_limits", n, config_path);

  std::vector<CollisionSphere> spheres;
  if (!config["spheres"] || !config["spheres"].IsMap())
    fail(config_path, "spheres: must map link names to lists of [x, y, z, radius]");
  for (const auto& entry : config["spheres"]) {
    const std::string name = entry.first.as<std::string>();
    const int li = r.linkIndex(name);
    if (li < 0) fail(config_path, "spheres." + name + ": no such link in the chain");
    for (size_t k = 0; k < entry.second.size(); ++k) {
      const YAML::Node s = entry.second[k];
      const std::string where = "spheres." + name + "[" + std::to_string(k) + "]";
      if (!s.IsSequence() || s.size() != 4)
        fail(config_path, where + ": must be [x, y, z, radius]");
      CollisionSphere cs;
      cs.link = li;
      cs.centre_link = Eigen::Vector3d(s[0].as<double>(), s[1].as<double>(), s[2].as<double>());
      cs.radius_m = s[3].as<double>();
      if (!cs.centre_link.allFinite() || !(cs.radius_m > 0) || cs.radius_m > 1.0)
        fail(config_path, where + ": centre must be finite and radius in (0, 1] m");
      spheres.push_back(cs);
    }
  }
  if (spheres.empty()) fail(config_path, "spheres: at least one sphere is required");
  r.setSpheres(std::move(spheres));
  return r;
}

int RobotModel::linkIndex(const std::string& name) const {
  for (size_t i = 0; i < link_names_.size(); ++i)
    if (link_names_[i] == name) return int(i);
  return -1;
}

void RobotModel::setSpheres(std::vector<CollisionSphere> spheres) {
  spheres_ = std::move(spheres);
  self_pairs_.clear();
  environment_spheres_.clear();
  const Joint& first = joints_.front();
  const bool first_turns_about_base_z =
      !first.prismatic &&
      (first.T_parent_joint.linear() * first.axis).cross(Eigen::Vector3d::UnitZ()).norm() < 1e-9 &&
      first.T_parent_joint.translation().head<2>().norm() < 1e-9;
  for (size_t s = 0; s < spheres_.size(); ++s) {
    const int j = link_parent_joint_[spheres_[s].link];
    const Eigen::Vector3d c = link_offset_[spheres_[s].link] * spheres_[s].centre_link;
    const bool fixed = j < 0 || (j == 0 && first_turns_about_base_z && c.head<2>().norm() < 1e-9);
    if (!fixed) environment_spheres_.push_back(int(s));
  }
  // Links whose moving-joint distance is small move together or touch by design: only links
  // three or more moving joints apart can collide with each other.
  for (size_t a = 0; a < spheres_.size(); ++a)
    for (size_t b = a + 1; b < spheres_.size(); ++b) {
      const int ja = link_parent_joint_[spheres_[a].link],
                jb = link_parent_joint_[spheres_[b].link];
      if (std::abs(ja - jb) >= 3) self_pairs_.emplace_back(int(a), int(b));
    }
  // Group by link pair; bound each link's spheres by one sphere around their mean centre.
  self_groups_.clear();
  auto bound = [&](int link, Eigen::Vector3d* centre, double* radius) {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    int n = 0;
    for (const CollisionSphere& s : spheres_)
      if (s.link == link) {
        sum += s.centre_link;
        ++n;
      }
    *centre = sum / std::max(1, n);
    *radius = 0;
    for (const CollisionSphere& s : spheres_)
      if (s.link == link)
        *radius = std::max(*radius, (s.centre_link - *centre).norm() + s.radius_m);
  };
  for (const auto& [a, b] : self_pairs_) {
    const int la = spheres_[a].link, lb = spheres_[b].link;
    auto it =
        std::find_if(self_groups_.begin(), self_groups_.end(),
                     [&](const SelfCollisionGroup& g) { return g.link_a == la && g.link_b == lb; });
    if (it == self_groups_.end()) {
      SelfCollisionGroup g;
      g.link_a = la;
      g.link_b = lb;
      bound(la, &g.centre_a, &g.radius_a);
      bound(lb, &g.centre_b, &g.radius_b);
      self_groups_.push_back(g);
      it = self_groups_.end() - 1;
    }
    it->pairs.emplace_back(a, b);
  }
}

void RobotModel::linkPoses(const Eigen::VectorXd& q, std::vector<Eigen::Isometry3d>* T) const {
  T->resize(link_names_.size());
  // The controller's hot path (about 15 000 calls per control step): rotations and translations
  // composed directly, with the common joint about its own z axis as two column mixes.
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();  // child frame of the last moving joint
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  int applied = -1;
  for (size_t i = 0; i < link_names_.size(); ++i) {
    const int j = link_parent_joint_[i];
    if (j > applied) {
      const Joint& joint = joints_[j];
      t += R * joint.T_parent_joint.translation();
      R = R * joint.T_parent_joint.linear();
      if (joint.prismatic) {
        t += R * (joint.axis * q[j]);
      } else if (joint.axis_is_z) {
        const double c = std::cos(q[j]), s = std::sin(q[j]);
        const Eigen::Vector3d x = R.col(0), y = R.col(1);
        R.col(0) = c * x + s * y;
        R.col(1) = c * y - s * x;
      } else {
        R = R * Eigen::AngleAxisd(q[j], joint.axis).toRotationMatrix();
      }
      applied = j;
    }
    Eigen::Isometry3d& out = (*T)[i];
    out.linear() = R * link_offset_[i].linear();
    out.translation() = t + R * link_offset_[i].translation();
  }
}

Eigen::Isometry3d RobotModel::tipPose(const Eigen::VectorXd& q) const {
  std::vector<Eigen::Isometry3d> T;
  linkPoses(q, &T);
  return T.back();
}

Eigen::MatrixXd RobotModel::tipJacobian(const Eigen::VectorXd& q) const {
  std::vector<Eigen::Isometry3d> T;
  linkPoses(q, &T);
  const Eigen::Vector3d tip = T.back().translation();
  Eigen::MatrixXd J(6, dof());
  for (int j = 0; j < dof(); ++j) {
    // The joint's frame is its child link's frame less that link's fixed offset.
    const Eigen::Isometry3d T_joint =
        T[joints_[j].child_link] * link_offset_[joints_[j].child_link].inverse();
    const Eigen::Vector3d axis = T_joint.linear() * joints_[j].axis;
    const Eigen::Vector3d lever = tip - T_joint.translation();
    for (int a = 0; a < 3; ++a) {
      const int b = (a + 1) % 3, c = (a + 2) % 3;
      J(a, j) = joints_[j].prismatic ? axis[a] : axis[b] * lever[c] - axis[c] * lever[b];
      J(3 + a, j) = joints_[j].prismatic ? 0.0 : axis[a];
    }
  }
  return J;
}

void RobotModel::sphereCentres(const std::vector<Eigen::Isometry3d>& T,
                               std::vector<Eigen::Vector3d>* centres) const {
  centres->resize(spheres_.size());
  for (size_t s = 0; s < spheres_.size(); ++s)
    (*centres)[s] = T[spheres_[s].link] * spheres_[s].centre_link;
}

bool RobotModel::withinLimits(const Eigen::VectorXd& q, double tol) const {
  return q.allFinite() && (q.array() >= limits_.lower.array() - tol).all() &&
         (q.array() <= limits_.upper.array() + tol).all();
}

Eigen::VectorXd RobotModel::clampToLimits(const Eigen::VectorXd& q) const {
  return q.cwiseMax(limits_.lower).cwiseMin(limits_.upper);
}

}  // namespace ngpmpc::model
