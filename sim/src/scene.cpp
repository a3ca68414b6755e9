#include "ngpmpc/sim/scene.h"

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "ngpmpc/sim/mesh_shape.h"
#include "ngpmpc/sim/shapes.h"

namespace ngpmpc::sim {
namespace {

using nlohmann::json;

// Reads fields of one JSON object and reports problems with their full JSON path.
class Reader {
 public:
  Reader(const json& j, std::string path, const std::string& source)
      : j_(j), path_(std::move(path)), source_(source) {
    if (!j_.is_object()) fail("", "must be an object");
  }

  [[noreturn]] void fail(const std::string& key, const std::string& what) const {
    std::string where = path_;
    if (!key.empty()) where += (where.empty() ? "" : ".") + key;
    throw SceneError(source_ + ": " + (where.empty() ? "(root)" : where) + ": " + what);
  }
  std::string at(const std::string& key) const { return path_.empty() ? key : path_ + "." + key; }
  bool has(const std::string& key) const { return j_.contains(key); }
  const json& raw(const std::string& key) const {
    if (!has(key)) fail(key, "missing required field");
    return j_[key];
  }
  Reader child(const std::string& key) const { return Reader(raw(key), at(key), source_); }

  double number(const std::string& key) const {
    const json& v = raw(key);
    if (!v.is_number()) fail(key, "must be a number");
    const double x = v.get<double>();
    if (!std::isfinite(x)) fail(key, "must be finite");
    return x;
  }
  double number(const std::string& key, double fallback) const {
    return has(key) ? number(key) : fallback;
  }
  double positive(const std::string& key) const {
    const double x = number(key);
    if (!(x > 0)) fail(key, "must be > 0 (got " + fmt(x) + ")");
    return x;
  }
  std::string string(const std::string& key) const {
    const json& v = raw(key);
    if (!v.is_string()) fail(key, "must be a string");
    return v.get<std::string>();
  }
  bool boolean(const std::string& key, bool fallback) const {
    if (!has(key)) return fallback;
    if (!j_[key].is_boolean()) fail(key, "must be true or false");
    return j_[key].get<bool>();
  }
  Eigen::VectorXd vec(const std::string& key, int n) const {
    const json& v = raw(key);
    if (!v.is_array() || int(v.size()) != n)
      fail(key, "must be an array of " + std::to_string(n) + " numbers");
    Eigen::VectorXd out(n);
    for (int i = 0; i < n; ++i) {
      if (!v[i].is_number() || !std::isfinite(v[i].get<double>()))
        fail(key + "[" + std::to_string(i) + "]", "must be a finite number");
      out[i] = v[i].get<double>();
    }
    return out;
  }
  static std::string fmt(double x) {
    std::ostringstream s;
    s << x;
    return s.str();
  }

 private:
  const json& j_;
  std::string path_;
  const std::string& source_;
};

Material readMaterial(const Reader& r, const Eigen::Vector3d& default_color) {
  Material m;
  m.color = default_color;
  if (r.has("texture")) {
    const std::string name = r.string("texture");
    if (!parseTexture(name, &m.texture))
      r.fail("texture",
             "unknown texture \"" + name +
                 "\" (expected plain, checker, stripes, noise, wood, dots, labels or charuco)");
  }
  auto colour = [&](const std::string& key, Eigen::Vector3d* out) {
    const Eigen::Vector3d c = r.vec(key, 3);
    for (int i = 0; i < 3; ++i)
      if (c[i] < 0 || c[i] > 1)
        r.fail(key + "[" + std::to_string(i) + "]",
               "must be in [0, 1] (linear RGB; got " + Reader::fmt(c[i]) + ")");
    *out = c;
  };
  if (r.has("color")) colour("color", &m.color);
  m.color2 = 0.35 * m.color + Eigen::Vector3d::Constant(0.05);
  if (r.has("color2")) colour("color2", &m.color2);
  if (r.has("seed")) {
    const double s = r.number("seed");
    if (s < 0 || s > 4294967295.0 || s != std::floor(s))
      r.fail("seed", "must be an integer in [0, 2^32)");
    m.seed = uint32_t(s);
  }
  if (r.has("specular")) {
    m.specular = r.number("specular");
    if (m.specular < 0 || m.specular > 1)
      r.fail("specular", "must be in [0, 1] (got " + Reader::fmt(m.specular) + ")");
  }
  if (r.has("board")) {
    const Reader b = r.child("board");
    if (b.has("squares")) {
      const Eigen::VectorXd n = b.vec("squares", 2);
      for (int i = 0; i < 2; ++i)
        if (!(n[i] >= 3 && n[i] <= 30 && n[i] == std::floor(n[i])))
          b.fail("squares[" + std::to_string(i) + "]", "must be an integer in [3, 30]");
      m.board_squares_x = int(n[0]);
      m.board_squares_y = int(n[1]);
    }
    if (b.has("square")) m.board_square_m = b.number("square");
    if (b.has("marker")) m.board_marker_m = b.number("marker");
    if (!(m.board_square_m > 0.002 && m.board_square_m <= 0.5))
      b.fail("square", "must be in (0.002, 0.5] m");
    if (!(m.board_marker_m > 0 && m.board_marker_m < m.board_square_m))
      b.fail("marker", "must be in (0, square) m");
    if (b.has("dictionary")) {
      const double d = b.number("dictionary");
      if (!(d >= 0 && d <= 20 && d == std::floor(d)))
        b.fail("dictionary", "must be an integer in [0, 20] (OpenCV's predefined dictionaries)");
      m.board_dictionary = int(d);
    }
  }
  return m;
}

ShapePtr readShape(const Reader& r, const std::filesystem::path& base_dir) {
  const std::string type = r.string("type");
  if (type == "box") {
    const Eigen::Vector3d size = r.vec("size", 3);
    for (int i = 0; i < 3; ++i)
      if (!(size[i] > 0))
        r.fail("size[" + std::to_string(i) + "]", "must be > 0 (got " + Reader::fmt(size[i]) + ")");
    return std::make_shared<BoxShape>(size);
  }
  if (type == "cylinder")
    return std::make_shared<RevolvedShape>(
        RevolvedShape::cylinder(r.positive("radius"), r.positive("height")));
  if (type == "sphere")
    return std::make_shared<RevolvedShape>(RevolvedShape::sphere(r.positive("radius")));
  if (type == "capsule") {
    const double radius = r.positive("radius"), height = r.positive("height");
    if (height < 2 * radius)
      r.fail("height", "must be >= 2 * radius (got " + Reader::fmt(height) + " < " +
                           Reader::fmt(2 * radius) + ")");
    return std::make_shared<RevolvedShape>(RevolvedShape::capsule(radius, height));
  }
  if (type == "bottle") {
    const json& prof = r.raw("profile");
    if (!prof.is_array() || prof.size() < 2)
      r.fail("profile", "must be an array of at least 2 [r, z] pairs");
    std::vector<Eigen::Vector2d> pts;
    for (size_t i = 0; i < prof.size(); ++i) {
      const std::string key = "profile[" + std::to_string(i) + "]";
      if (!prof[i].is_array() || prof[i].size() != 2 || !prof[i][0].is_number() ||
          !prof[i][1].is_number())
        r.fail(key, "must be an [r, z] pair of numbers");
      const Eigen::Vector2d p(prof[i][0].get<double>(), prof[i][1].get<double>());
      if (!p.allFinite()) r.fail(key, "must be finite");
      if (p.x() < 0) r.fail(key + "[0]", "radius must be >= 0 (got " + Reader::fmt(p.x()) + ")");
      if (i == 0 && p.y() != 0)
        r.fail(key + "[1]", "first z must be 0 (got " + Reader::fmt(p.y()) + ")");
      if (i > 0 && !(p.y() > pts.back().y()))
        r.fail(key + "[1]", "z must increase strictly (got " + Reader::fmt(p.y()) + " after " +
                                Reader::fmt(pts.back().y()) + ")");
      pts.push_back(p);
    }
    bool any = false;
    for (const auto& p : pts) any = any || p.x() > 0;
    if (!any) r.fail("profile", "at least one radius must be > 0");
    return std::make_shared<RevolvedShape>(RevolvedShape::bottle(pts));
  }
  if (type == "mug") {
    const double radius = r.positive("radius"), height = r.positive("height");
    const double wall = r.positive("wall");
    if (wall >= radius) r.fail("wall", "must be < radius (got " + Reader::fmt(wall) + ")");
    if (wall >= height) r.fail("wall", "must be < height (got " + Reader::fmt(wall) + ")");
    const Reader h = r.child("handle");
    const double hr = h.positive("radius"), ht = h.positive("thickness");
    if (ht >= 2 * hr) h.fail("thickness", "must be < 2 * radius, or the handle has no hole");
    return std::make_shared<MugShape>(radius, height, wall, hr, ht);
  }
  if (type == "bowl") {
    const double radius = r.positive("radius"), height = r.positive("height");
    const double wall = r.positive("wall");
    if (height > radius)
      r.fail("height",
             "must be <= radius (got " + Reader::fmt(height) + " > " + Reader::fmt(radius) + ")");
    if (wall >= radius) r.fail("wall", "must be < radius (got " + Reader::fmt(wall) + ")");
    return std::make_shared<RevolvedShape>(RevolvedShape::bowl(radius, height, wall));
  }
  if (type == "mesh") {
    const std::string rel = r.string("path");
    const double scale = r.has("scale") ? r.positive("scale") : 1.0;
    const std::filesystem::path file = base_dir / rel;
    if (!std::filesystem::is_regular_file(file))
      r.fail("path", "mesh file not found: " + file.string());
    try {
      return std::make_shared<MeshShape>(loadMeshFile(file, scale));
    } catch (const std::runtime_error& e) {
      r.fail("path", e.what());
    }
  }
  r.fail("type", "unknown shape \"" + type +
                     "\" (expected box, cylinder, sphere, capsule, bottle, mug, bowl or mesh)");
}

}  // namespace

Eigen::AlignedBox3d Table::box() const {
  return {
      Eigen::Vector3d(center.x() - 0.5 * size.x(), center.y() - 0.5 * size.y(), top_z - thickness),
      Eigen::Vector3d(center.x() + 0.5 * size.x(), center.y() + 0.5 * size.y(), top_z)};
}

Eigen::Isometry3d poseFromRpyDeg(const Eigen::Vector3d& position, const Eigen::Vector3d& rpy) {
  const Eigen::Vector3d r = rpy * M_PI / 180.0;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = (Eigen::AngleAxisd(r.z(), Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(r.y(), Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(r.x(), Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() = position;
  return T;
}

bool uprightFootprint(const SceneObject& o, Footprint* f) {
  const Eigen::Matrix3d& R = o.T_base_object.linear();
  if ((R.col(2) - Eigen::Vector3d::UnitZ()).norm() > 1e-9) return false;
  const Eigen::Vector3d t = o.T_base_object.translation();
  f->centre = t.head<2>();
  f->yaw = std::atan2(R(1, 0), R(0, 0));
  f->base_z = t.z();
  if (const auto* box = dynamic_cast<const BoxShape*>(o.shape.get())) {
    f->disc = false;
    f->half = 0.5 * box->size().head<2>();
    f->top_z = t.z() + box->size().z();
    return true;
  }
  const auto* rev = dynamic_cast<const RevolvedShape*>(o.shape.get());
  if (rev && rev->kind() == RevolvedShape::Kind::kCylinder) {
    f->disc = true;
    f->radius = rev->radius();
    f->top_z = t.z() + rev->height();
    return true;
  }
  return false;
}

bool Footprint::contains(const Eigen::Vector2d& p, double margin) const {
  const Eigen::Vector2d d = p - centre;
  if (disc) return d.norm() <= radius + margin;
  const Eigen::Vector2d u = Eigen::Rotation2Dd(-yaw) * d;
  return std::abs(u.x()) <= half.x() + margin && std::abs(u.y()) <= half.y() + margin;
}

double Footprint::depthInside(const Eigen::Vector2d& p) const {
  const Eigen::Vector2d d = p - centre;
  if (disc) return radius - d.norm();
  const Eigen::Vector2d u = Eigen::Rotation2Dd(-yaw) * d;
  return std::min(half.x() - std::abs(u.x()), half.y() - std::abs(u.y()));
}

bool Footprint::encloses(const Footprint& o) const {
  constexpr double kTolerance = 1e-9;
  if (o.disc) {
    // A disc lies inside a rectangle or a disc when its centre is at least its radius deep.
    return contains(o.centre) && depthInside(o.centre) >= o.radius - kTolerance;
  }
  for (int c = 0; c < 4; ++c) {
    const Eigen::Vector2d corner(c & 1 ? o.half.x() : -o.half.x(),
                                 c & 2 ? o.half.y() : -o.half.y());
    if (!contains(o.centre + Eigen::Rotation2Dd(o.yaw) * corner, kTolerance)) return false;
  }
  return true;
}

namespace {

// Finds which upright boxes and cylinders stand on the top faces of others (see SceneObject).
void resolveSupports(std::vector<SceneObject>& objects) {
  constexpr double kContactTolerance = 1e-7;  // metres between a base and the top below it
  std::vector<Footprint> feet(objects.size());
  std::vector<char> upright(objects.size());
  for (size_t i = 0; i < objects.size(); ++i) {
    objects[i].resting_on = -1;
    objects[i].supports.clear();
    upright[i] = uprightFootprint(objects[i], &feet[i]);
  }
  for (size_t b = 0; b < objects.size(); ++b) {
    if (!upright[b] || objects[b].on_table) continue;
    for (size_t a = 0; a < objects.size(); ++a) {
      if (a == b || !upright[a] || std::abs(feet[b].base_z - feet[a].top_z) > kContactTolerance)
        continue;
      if (!feet[a].encloses(feet[b])) continue;
      objects[b].resting_on = int(a);
      objects[a].supports.push_back(int(b));
      break;
    }
  }
}

}  // namespace

void Scene::addObject(std::string name, ShapePtr shape, const Eigen::Isometry3d& T,
                      const Material& material) {
  SceneObject o;
  o.name = std::move(name);
  o.shape = std::move(shape);
  o.T_base_object = T;
  o.material = material;
  const Eigen::AlignedBox3d b = o.shape->bounds();
  for (int c = 0; c < 8; ++c)
    o.bounds_base.extend(T * b.corner(Eigen::AlignedBox3d::CornerType(c)));
  const bool upright = (T.linear().col(2) - Eigen::Vector3d::UnitZ()).norm() < 1e-9;
  const Eigen::AlignedBox3d tb = table.box();
  o.on_table = upright && std::abs(T.translation().z() - table.top_z) < 1e-9 &&
               o.bounds_base.min().x() >= tb.min().x() && o.bounds_base.max().x() <= tb.max().x() &&
               o.bounds_base.min().y() >= tb.min().y() && o.bounds_base.max().y() <= tb.max().y();
  objects.push_back(std::move(o));
  resolveSupports(objects);
}

Scene parseScene(const std::string& text, const std::filesystem::path& base_dir,
                 const std::string& source) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {  // syntax, and numbers beyond a double (out_of_range)
    throw SceneError(source + ": not valid JSON: " + e.what());
  }
  const Reader root(j, "", source);
  const std::string format = root.string("format");
  if (format != "ngpmpc-scene/1")
    root.fail("format", "must be \"ngpmpc-scene/1\" (got \"" + format + "\")");
  Scene scene;
  scene.name = root.has("name") ? root.string("name") : std::string("unnamed");

  const Reader t = root.child("table");
  scene.table.top_z = t.number("top_z");
  scene.table.center = t.vec("center", 2);
  scene.table.size = t.vec("size", 2);
  for (int i = 0; i < 2; ++i)
    if (!(scene.table.size[i] > 0))
      t.fail("size[" + std::to_string(i) + "]",
             "must be > 0 (got " + Reader::fmt(scene.table.size[i]) + ")");
  scene.table.thickness = t.positive("thickness");
  scene.table.material = t.has("material")
                             ? readMaterial(t.child("material"), Eigen::Vector3d(0.55, 0.38, 0.22))
                             : Material{TextureKind::kWood, {0.55, 0.38, 0.22}, {0.3, 0.2, 0.1}, 1};

  const Reader w = root.child("workspace");
  scene.workspace_min = w.vec("min", 3);
  scene.workspace_max = w.vec("max", 3);
  for (int i = 0; i < 3; ++i)
    if (!(scene.workspace_max[i] > scene.workspace_min[i]))
      w.fail("max[" + std::to_string(i) + "]", "must be > min[" + std::to_string(i) + "] (got " +
                                                   Reader::fmt(scene.workspace_max[i]) + " <= " +
                                                   Reader::fmt(scene.workspace_min[i]) + ")");

  if (root.has("environment")) {
    const Reader e = root.child("environment");
    scene.walls = e.boolean("walls", false);
    if (e.has("seed")) scene.environment_seed = uint32_t(std::max(0.0, e.number("seed")));
  }

  const json& objs = root.has("objects") ? root.raw("objects") : json::array();
  if (!objs.is_array()) root.fail("objects", "must be an array");
  for (size_t i = 0; i < objs.size(); ++i) {
    const Reader o(objs[i], "objects[" + std::to_string(i) + "]", source);
    const std::string name = o.has("name") ? o.string("name") : "object" + std::to_string(i);
    ShapePtr shape = readShape(o.child("shape"), base_dir);
    const Eigen::Vector3d position = o.vec("position", 3);
    const Eigen::Vector3d rpy =
        o.has("rpy_deg") ? Eigen::Vector3d(o.vec("rpy_deg", 3)) : Eigen::Vector3d::Zero();
    const Material material =
        o.has("material") ? readMaterial(o.child("material"), Eigen::Vector3d(0.6, 0.6, 0.6))
                          : Material{};
    scene.addObject(name, shape, poseFromRpyDeg(position, rpy), material);
  }
  return scene;
}

Scene loadScene(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) throw SceneError(path.string() + ": cannot open scene file");
  std::stringstream text;
  text << in.rdbuf();
  Scene scene = parseScene(text.str(), path.parent_path(), path.string());
  scene.file = path;
  return scene;
}

}  // namespace ngpmpc::sim
