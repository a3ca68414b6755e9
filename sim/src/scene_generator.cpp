#include "ngpmpc/sim/scene_generator.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <random>
#include <set>
#include <stdexcept>

#include "ngpmpc/sim/mesh_shape.h"
#include "ngpmpc/sim/scene.h"
#include "ngpmpc/sim/shapes.h"

namespace ngpmpc::sim {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;
using nlohmann::json;

// Uniform draws from mt19937's fully specified output, so a seed gives the same scene with any
// standard library (std::uniform_real_distribution's algorithm is implementation-defined).
class Rng {
 public:
  explicit Rng(uint32_t seed) : gen_(seed * 2654435761u + 0x9e3779b9u) {}
  double uniform() {
    const uint64_t hi = gen_() >> 5, lo = gen_() >> 6;  // 27 + 26 bits
    return double((hi << 26) | lo) / double(uint64_t(1) << 53);
  }
  double uniform(double a, double b) { return a + (b - a) * uniform(); }
  int integer(int a, int b) { return a + int(gen_() % uint32_t(b - a + 1)); }  // [a, b]
  bool chance(double p) { return uniform() < p; }

 private:
  std::mt19937 gen_;
};

// Lengths are drawn on a 0.1 mm grid and angles on 0.01 degrees, so files read cleanly and the
// reader sees exactly the values the generator placed.
double mm(double metres) { return std::round(metres * 1e4) / 1e4; }
double len(Rng& rng, double a, double b) { return mm(rng.uniform(a, b)); }

// One object of an item, in the item's frame (origin on the support plane, yaw applied later).
struct Part {
  std::string name;
  json shape;
  ShapePtr solid;
  Vector3d rpy_deg = Vector3d::Zero();  // in the item frame, before the item's yaw
  Vector3d position = Vector3d::Zero();
  json material;
  std::vector<Vector3d> points;  // surface points (facet vertices), for footprints and resting
};

// A placement: one or more parts that travel together, with its features.
struct Item {
  std::vector<Part> parts;
  std::set<std::string> features;
  bool edge = false;  // placed at a workspace edge
};

Part part(const std::string& name, json shape, ShapePtr solid) {
  Part p;
  p.name = name;
  p.shape = std::move(shape);
  p.solid = std::move(solid);
  return p;
}

// --- Shapes ----------------------------------------------------------------------------------

Part box(const std::string& name, const Vector3d& size) {
  return part(name, {{"type", "box"}, {"size", {size.x(), size.y(), size.z()}}},
              std::make_shared<BoxShape>(size));
}
Part cylinder(const std::string& name, double r, double h) {
  return part(name, {{"type", "cylinder"}, {"radius", r}, {"height", h}},
              std::make_shared<RevolvedShape>(RevolvedShape::cylinder(r, h)));
}
Part sphere(const std::string& name, double r) {
  return part(name, {{"type", "sphere"}, {"radius", r}},
              std::make_shared<RevolvedShape>(RevolvedShape::sphere(r)));
}
Part capsule(const std::string& name, double r, double h) {
  return part(name, {{"type", "capsule"}, {"radius", r}, {"height", h}},
              std::make_shared<RevolvedShape>(RevolvedShape::capsule(r, h)));
}
Part bottle(const std::string& name, Rng& rng) {
  // Body, shoulder and neck: a wide base, an optional waist, then a narrowing top.
  const double r = len(rng, 0.025, 0.045), h = len(rng, 0.10, 0.20);
  std::vector<Vector2d> profile = {{r, 0.0},
                                   {mm(r * rng.uniform(0.85, 1.05)), mm(0.35 * h)},
                                   {r, mm(0.65 * h)},
                                   {mm(r * rng.uniform(0.45, 0.7)), mm(0.85 * h)},
                                   {mm(r * rng.uniform(0.3, 0.45)), h}};
  json prof = json::array();
  for (const Vector2d& p : profile) prof.push_back({p.x(), p.y()});
  return part(name, {{"type", "bottle"}, {"profile", prof}},
              std::make_shared<RevolvedShape>(RevolvedShape::bottle(profile)));
}
Part mug(const std::string& name, Rng& rng) {
  const double r = len(rng, 0.03, 0.045), h = len(rng, 0.07, 0.11), wall = len(rng, 0.004, 0.007);
  const double hr = len(rng, 0.022, 0.032), ht = len(rng, 0.008, 0.013);
  return part(name,
              {{"type", "mug"},
               {"radius", r},
               {"height", h},
               {"wall", wall},
               {"handle", {{"radius", hr}, {"thickness", ht}}}},
              std::make_shared<MugShape>(r, h, wall, hr, ht));
}
Part bowl(const std::string& name, Rng& rng) {
  const double r = len(rng, 0.06, 0.09), h = mm(r * rng.uniform(0.6, 0.95)),
               wall = len(rng, 0.004, 0.007);
  return part(name, {{"type", "bowl"}, {"radius", r}, {"height", h}, {"wall", wall}},
              std::make_shared<RevolvedShape>(RevolvedShape::bowl(r, h, wall)));
}
Part meshPart(const std::string& name, const std::string& path, TriangleMesh mesh,
              std::vector<std::pair<std::string, TriangleMesh>>* meshes) {
  bool known = false;
  for (const auto& [p, m] : *meshes) known = known || p == path;
  if (!known) meshes->emplace_back(path, mesh);
  return part(name, {{"type", "mesh"}, {"path", path}, {"scale", 1.0}},
              std::make_shared<MeshShape>(std::move(mesh)));
}

// Triangulates a simple polygon (counterclockwise) by ear clipping.
std::vector<std::array<int, 3>> triangulate(const std::vector<Vector2d>& poly) {
  auto cross = [](const Vector2d& a, const Vector2d& b, const Vector2d& c) {
    return (b - a).x() * (c - a).y() - (b - a).y() * (c - a).x();
  };
  std::vector<int> idx(poly.size());
  for (size_t i = 0; i < poly.size(); ++i) idx[i] = int(i);
  std::vector<std::array<int, 3>> out;
  while (idx.size() > 3) {
    bool clipped = false;
    for (size_t k = 0; k < idx.size() && !clipped; ++k) {
      const int a = idx[(k + idx.size() - 1) % idx.size()], b = idx[k],
                c = idx[(k + 1) % idx.size()];
      if (cross(poly[a], poly[b], poly[c]) <= 1e-14) continue;  // reflex or flat
      bool empty = true;
      for (int j : idx) {
        if (j == a || j == b || j == c) continue;
        const Vector2d& p = poly[j];
        if (cross(poly[a], poly[b], p) >= 0 && cross(poly[b], poly[c], p) >= 0 &&
            cross(poly[c], poly[a], p) >= 0) {
          empty = false;
          break;
        }
      }
      if (!empty) continue;
      out.push_back({a, b, c});
      idx.erase(idx.begin() + long(k));
      clipped = true;
    }
    if (!clipped) throw std::logic_error("scene generator: polygon cannot be triangulated");
  }
  out.push_back({idx[0], idx[1], idx[2]});
  return out;
}

// A closed prism: `outline` (counterclockwise, in the x-z plane) extruded over y in
// [-depth/2, depth/2], faces wound outwards.
TriangleMesh prism(const std::vector<Vector2d>& outline, double depth) {
  TriangleMesh m;
  const float y0 = float(-0.5 * depth), y1 = float(0.5 * depth);
  auto at = [&](const Vector2d& p, float y) {
    return Eigen::Vector3f(float(p.x()), y, float(p.y()));
  };
  // Counterclockwise in (x, z) seen from -y: the face at y0 faces -y with this order.
  for (const auto& t : triangulate(outline)) {
    m.addTriangle(at(outline[t[0]], y0), at(outline[t[1]], y0), at(outline[t[2]], y0));
    m.addTriangle(at(outline[t[0]], y1), at(outline[t[2]], y1), at(outline[t[1]], y1));
  }
  for (size_t i = 0; i < outline.size(); ++i) {
    const Vector2d& a = outline[i];
    const Vector2d& b = outline[(i + 1) % outline.size()];
    m.addTriangle(at(a, y0), at(b, y1), at(b, y0));
    m.addTriangle(at(a, y0), at(a, y1), at(b, y1));
  }
  return m;
}

// Signed volume (positive when the faces are wound outwards).
double signedVolume(const TriangleMesh& m) {
  double v = 0;
  for (const Eigen::Vector3i& t : m.triangles)
    v += m.vertices[t[0]].cast<double>().dot(
        m.vertices[t[1]].cast<double>().cross(m.vertices[t[2]].cast<double>()));
  return v / 6;
}

void windOutwards(TriangleMesh* m) {
  if (signedVolume(*m) < 0)
    for (Eigen::Vector3i& t : m->triangles) std::swap(t[1], t[2]);
}

// The same surface with shared vertices welded and zero-area triangles (the revolved facets
// that meet at the axis) dropped: smaller files, and no degenerate faces for mesh readers.
TriangleMesh welded(const TriangleMesh& in) {
  TriangleMesh out;
  std::map<std::array<float, 3>, int> index;
  std::vector<int> remap(in.vertices.size());
  for (size_t v = 0; v < in.vertices.size(); ++v) {
    const std::array<float, 3> key = {in.vertices[v].x(), in.vertices[v].y(), in.vertices[v].z()};
    auto [it, added] = index.emplace(key, int(out.vertices.size()));
    if (added) out.vertices.push_back(in.vertices[v]);
    remap[v] = it->second;
  }
  for (const Eigen::Vector3i& t : in.triangles) {
    const Eigen::Vector3i r(remap[size_t(t[0])], remap[size_t(t[1])], remap[size_t(t[2])]);
    const Eigen::Vector3f n = (out.vertices[size_t(r[1])] - out.vertices[size_t(r[0])])
                                  .cross(out.vertices[size_t(r[2])] - out.vertices[size_t(r[0])]);
    if (r[0] != r[1] && r[1] != r[2] && r[0] != r[2] && n.norm() > 0) out.triangles.push_back(r);
  }
  return out;
}

// An arch: a block with a round-topped opening from below.
TriangleMesh archMesh(double width, double height, double opening, double spring, double depth) {
  const double r = 0.5 * opening;
  std::vector<Vector2d> o = {{-0.5 * width, 0}, {-r, 0}, {-r, spring}};
  constexpr int kArc = 24;
  for (int k = 1; k < kArc; ++k) {
    const double a = M_PI - M_PI * k / kArc;
    o.emplace_back(r * std::cos(a), spring + r * std::sin(a));
  }
  o.insert(o.end(),
           {{r, spring}, {r, 0}, {0.5 * width, 0}, {0.5 * width, height}, {-0.5 * width, height}});
  TriangleMesh m = welded(prism(o, depth));
  windOutwards(&m);
  return m;
}

// A shelf: a board on two legs (a Pi-shaped prism), air under the board.
TriangleMesh shelfMesh(double width, double height, double leg, double board, double depth) {
  const double w = 0.5 * width;
  const std::vector<Vector2d> o = {{-w, 0},
                                   {-w + leg, 0},
                                   {-w + leg, height - board},
                                   {w - leg, height - board},
                                   {w - leg, 0},
                                   {w, 0},
                                   {w, height},
                                   {-w, height}};
  TriangleMesh m = welded(prism(o, depth));
  windOutwards(&m);
  return m;
}

// A bracket: a post with an arm cantilevered from its top (a Gamma-shaped prism).
TriangleMesh bracketMesh(double post, double height, double arm, double arm_thickness,
                         double depth) {
  const double x0 = -0.5 * post;
  const std::vector<Vector2d> o = {{x0, 0},
                                   {x0 + post, 0},
                                   {x0 + post, height - arm_thickness},
                                   {x0 + post + arm, height - arm_thickness},
                                   {x0 + post + arm, height},
                                   {x0, height}};
  TriangleMesh m = welded(prism(o, depth));
  windOutwards(&m);
  return m;
}

// A bowl turned over onto its rim: the rim annulus becomes the base on z = 0.
TriangleMesh upturnedBowlMesh(double radius, double height, double wall) {
  TriangleMesh m = RevolvedShape::bowl(radius, height, wall).tessellate(96);
  for (Eigen::Vector3f& v : m.vertices) v.z() = float(height) - v.z();
  for (Eigen::Vector3i& t : m.triangles) std::swap(t[1], t[2]);  // the mirror flipped them
  m = welded(m);
  windOutwards(&m);
  return m;
}

// --- Materials -------------------------------------------------------------------------------

const char* const kTextures[] = {"checker", "stripes", "noise", "wood", "dots", "labels"};

json colour(const Vector3d& c) { return {mm(c.x()), mm(c.y()), mm(c.z())}; }

json objectMaterial(Rng& rng, std::set<std::string>* features) {
  json m;
  const double kind = rng.uniform();
  Vector3d c(rng.uniform(0.15, 0.95), rng.uniform(0.15, 0.95), rng.uniform(0.15, 0.95));
  if (kind < 0.15) {
    // Dark: a few per cent albedo, barely any texture contrast.
    c *= rng.uniform(0.04, 0.12);
    m["texture"] = rng.chance(0.5) ? "plain" : "noise";
    m["color2"] = colour(0.8 * c);
    features->insert("dark");
  } else if (kind < 0.35) {
    m["texture"] = "plain";
    features->insert("untextured");
  } else {
    m["texture"] = kTextures[rng.integer(0, 5)];
    m["color2"] =
        colour(Vector3d(rng.uniform(0.05, 0.95), rng.uniform(0.05, 0.95), rng.uniform(0.05, 0.95)));
  }
  m["color"] = colour(c);
  m["seed"] = rng.integer(1, 100000);
  if (rng.chance(0.2)) {
    m["specular"] = mm(rng.uniform(0.3, 0.9));
    features->insert("shiny");
  }
  return m;
}

json tableMaterial(Rng& rng, std::string* level) {
  // From strong texture to nearly none: the trainer and the table-plane rule must cope with all.
  const int k = rng.integer(0, 3);
  const Vector3d c(rng.uniform(0.35, 0.7), rng.uniform(0.25, 0.55), rng.uniform(0.15, 0.45));
  json m = {{"color", colour(c)}, {"seed", rng.integer(1, 100000)}};
  if (k == 0) {
    *level = "strong";
    m["texture"] = rng.chance(0.5) ? "checker" : "wood";
    m["color2"] = colour(0.35 * c);
  } else if (k == 1) {
    *level = "medium";
    m["texture"] = rng.chance(0.5) ? "noise" : "wood";
    m["color2"] = colour(0.7 * c);
  } else if (k == 2) {
    *level = "faint";
    m["texture"] = "noise";
    m["color2"] = colour(0.93 * c);
  } else {
    *level = "plain";
    m["texture"] = "plain";
  }
  return m;
}

// Facets per circle for the surface points: the chord error r (1 - cos(pi / 360)) stays under
// 4 um for r <= 0.1 m, well inside the resting clearance.
constexpr int kFacets = 360;
constexpr double kChordError = 4e-6;

// --- Items -----------------------------------------------------------------------------------

class Builder {
 public:
  Builder(Rng& rng, const std::filesystem::path& ycb_dir) : rng_(rng) {
    const char* const kYcb[] = {"003_cracker_box",    "004_sugar_box",   "005_tomato_soup_can",
                                "006_mustard_bottle", "009_gelatin_box", "010_potted_meat_can"};
    for (const char* name : kYcb) {
      const std::filesystem::path file = ycb_dir / (std::string(name) + ".obj");
      if (!std::filesystem::is_regular_file(file))
        throw std::runtime_error("scene generator: YCB mesh not found: " + file.string() +
                                 " (set the YCB folder with --ycb-dir)");
      ycb_.emplace_back(name, file);
    }
  }
  std::vector<std::pair<std::string, TriangleMesh>> meshes;

  Part ycb(int k) {
    const auto& [name, file] = ycb_[size_t(k)];
    return meshPart(name, "meshes/" + name + ".obj", loadMeshFile(file, 1.0), &meshes);
  }

  // A standing primitive or YCB object.
  Part upright() {
    switch (rng_.integer(0, 7)) {
      case 0:
        return box("box", {len(rng_, 0.04, 0.14), len(rng_, 0.04, 0.12), len(rng_, 0.03, 0.17)});
      case 1:
        return cylinder("can", len(rng_, 0.025, 0.05), len(rng_, 0.05, 0.17));
      case 2:
        return sphere("ball", len(rng_, 0.025, 0.05));
      case 3: {
        const double r = len(rng_, 0.018, 0.035);
        return capsule("capsule", r, mm(2 * r + rng_.uniform(0.02, 0.12)));
      }
      case 4:
        return bottle("bottle", rng_);
      case 5:
        return bowl("bowl", rng_);
      default:
        return ycb(rng_.integer(0, 5));
    }
  }

  Item make(const std::string& recipe) {
    Item item;
    if (recipe == "upright") {
      item.parts.push_back(upright());
      if (item.parts[0].shape["type"] == "mesh") item.features.insert("ycb");
    } else if (recipe == "lying") {
      // On its side: round things roll onto a line contact.
      const int k = rng_.integer(0, 3);
      Part p = k == 0   ? cylinder("lying_can", len(rng_, 0.025, 0.045), len(rng_, 0.08, 0.16))
               : k == 1 ? capsule("lying_capsule", 0.025, len(rng_, 0.08, 0.15))
               : k == 2 ? bottle("lying_bottle", rng_)
                        : ycb(rng_.chance(0.5) ? 2 : 5);
      if (k == 3) item.features.insert("ycb");
      p.rpy_deg = {90, 0, 0};
      item.parts.push_back(p);
      item.features.insert("lying");
    } else if (recipe == "tilted") {
      // Leaning on one edge of its base (a line or point contact).
      Part p = rng_.chance(0.5)
                   ? box("tilted_box",
                         {len(rng_, 0.05, 0.1), len(rng_, 0.04, 0.08), len(rng_, 0.06, 0.14)})
                   : cylinder("tilted_can", len(rng_, 0.025, 0.04), len(rng_, 0.07, 0.14));
      p.rpy_deg = {std::round(rng_.uniform(12, 35) * 100) / 100, 0, 0};
      item.parts.push_back(p);
      item.features.insert("tilted");
    } else if (recipe == "stack") {
      item.features.insert("stacked");
      const bool round = rng_.chance(0.35);
      const double ha = len(rng_, 0.03, 0.09);
      Part a = round ? cylinder("stack_base", len(rng_, 0.05, 0.075), ha)
                     : box("stack_base", {len(rng_, 0.09, 0.16), len(rng_, 0.09, 0.14), ha});
      item.parts.push_back(a);
      Footprint fa;
      fa.disc = round;
      fa.radius = round ? a.shape["radius"].get<double>() : 0;
      if (!round)
        fa.half = {0.5 * a.shape["size"][0].get<double>(), 0.5 * a.shape["size"][1].get<double>()};
      // The widest the top object may be and stay 5 mm inside the base's top face.
      const double room = (round ? fa.radius : std::min(fa.half.x(), fa.half.y())) - 0.005;
      const int top = rng_.integer(0, 2);
      if (top == 0) {
        const double s = len(rng_, 0.5 * room, 0.95 * room);
        Part b =
            box("stacked_box", {mm(s * 1.4142 * 0.98), mm(s * 1.4142 * 0.7), len(rng_, 0.03, 0.1)});
        // Any yaw keeps a box of this half-diagonal (< s) inside.
        b.rpy_deg = {0, 0, std::round(rng_.uniform(-45, 45) * 100) / 100};
        b.position = {0, 0, ha};
        item.parts.push_back(b);
      } else if (top == 1) {
        Part b = cylinder("stacked_can", len(rng_, 0.5 * room, 0.9 * room), len(rng_, 0.03, 0.1));
        b.position = {mm(rng_.uniform(-0.1, 0.1) * room), 0, ha};
        item.parts.push_back(b);
      } else {
        // A can lying across the top: a line contact, kept clear.
        Part b = cylinder("stacked_lying_can", len(rng_, 0.02, 0.035), mm(1.6 * room));
        b.rpy_deg = {90, 0, 0};
        b.position = {0, mm(0.8 * room), ha};  // centred across the top; resting height by pose()
        item.parts.push_back(b);
      }
    } else if (recipe == "mug") {
      item.parts.push_back(mug("mug", rng_));
      item.features.insert({"overhang", "mug_handle"});
    } else if (recipe == "upturned_bowl") {
      const double r = len(rng_, 0.055, 0.085), h = mm(r * rng_.uniform(0.6, 0.95)),
                   wall = len(rng_, 0.004, 0.007);
      const std::string name = "upturned_bowl_" + std::to_string(meshes.size());
      item.parts.push_back(meshPart("upturned_bowl", "meshes/" + name + ".obj",
                                    upturnedBowlMesh(r, h, wall), &meshes));
      item.features.insert({"overhang", "upturned_bowl"});
    } else if (recipe == "arch") {
      const double w = len(rng_, 0.12, 0.2), opening = mm(w * rng_.uniform(0.4, 0.6));
      const double spring = len(rng_, 0.02, 0.06),
                   h = mm(spring + 0.5 * opening + rng_.uniform(0.015, 0.04));
      const std::string name = "arch_" + std::to_string(meshes.size());
      item.parts.push_back(meshPart("arch", "meshes/" + name + ".obj",
                                    archMesh(w, h, opening, spring, len(rng_, 0.04, 0.08)),
                                    &meshes));
      item.features.insert({"overhang", "arch"});
    } else if (recipe == "shelf") {
      const double w = len(rng_, 0.16, 0.26), h = len(rng_, 0.09, 0.16);
      const std::string name = "shelf_" + std::to_string(meshes.size());
      item.parts.push_back(meshPart(
          "shelf", "meshes/" + name + ".obj",
          shelfMesh(w, h, len(rng_, 0.015, 0.03), len(rng_, 0.012, 0.025), len(rng_, 0.08, 0.14)),
          &meshes));
      item.features.insert({"overhang", "shelf"});
    } else if (recipe == "bracket") {
      const std::string name = "bracket_" + std::to_string(meshes.size());
      item.parts.push_back(
          meshPart("bracket", "meshes/" + name + ".obj",
                   bracketMesh(len(rng_, 0.02, 0.035), len(rng_, 0.1, 0.16), len(rng_, 0.07, 0.13),
                               len(rng_, 0.015, 0.025), len(rng_, 0.03, 0.06)),
                   &meshes));
      item.features.insert({"overhang", "bracket"});
    } else if (recipe == "rod") {
      // 8-15 mm thick: a dowel standing, or lying flat.
      const double r = len(rng_, 0.004, 0.0075);
      if (rng_.chance(0.6)) {
        item.parts.push_back(cylinder("rod", r, len(rng_, 0.08, 0.18)));
      } else {
        Part p = cylinder("lying_rod", r, len(rng_, 0.12, 0.22));
        p.rpy_deg = {90, 0, 0};
        item.parts.push_back(p);
        item.features.insert("lying");
      }
      item.features.insert("thin");
    } else if (recipe == "gap") {
      // Two objects side by side, 1-2 cm apart: exact for upright cylinders and boxes.
      const double gap = len(rng_, 0.01, 0.02);
      if (rng_.chance(0.5)) {
        const double r1 = len(rng_, 0.025, 0.04), r2 = len(rng_, 0.025, 0.04);
        Part a = cylinder("gap_can_a", r1, len(rng_, 0.06, 0.15));
        Part b = cylinder("gap_can_b", r2, len(rng_, 0.06, 0.15));
        a.position = {-(r1 + 0.5 * gap), 0, 0};
        b.position = {r2 + 0.5 * gap, 0, 0};
        item.parts = {a, b};
      } else {
        const double w1 = len(rng_, 0.04, 0.08), w2 = len(rng_, 0.04, 0.08);
        const double depth = len(rng_, 0.05, 0.1);
        Part a = box("gap_box_a", {w1, depth, len(rng_, 0.05, 0.14)});
        Part b = box("gap_box_b", {w2, depth, len(rng_, 0.05, 0.14)});
        a.position = {-(0.5 * w1 + 0.5 * gap), 0, 0};
        b.position = {0.5 * w2 + 0.5 * gap, 0, 0};
        item.parts = {a, b};
      }
      item.features.insert("gap");
    } else {
      throw std::logic_error("scene generator: unknown recipe " + recipe);
    }
    for (Part& p : item.parts)
      for (const Eigen::Vector3f& v : p.solid->tessellate(kFacets).vertices)
        p.points.push_back(v.cast<double>());
    return item;
  }

 private:
  Rng& rng_;
  std::vector<std::pair<std::string, std::filesystem::path>> ycb_;
};

// The placed form of an item: each part's pose in the base frame and the item's footprint.
struct Placed {
  std::vector<Eigen::Isometry3d> poses;
  std::vector<Vector3d> rpy_deg;
  Vector2d centre;
  double radius = 0;
  double top = 0;
};

double round2(double deg) { return std::round(deg * 100) / 100; }

// Poses the item at (x, y) with `yaw`: upright parts keep their heights (glued bases), the
// others are lowered onto their support plane to `kRestClearance` above it.
Placed pose(const Item& item, const Vector2d& xy, double yaw_deg, double table_z) {
  Placed out;
  const Eigen::Rotation2Dd yaw(yaw_deg * M_PI / 180);
  Eigen::AlignedBox2d extent;
  out.top = table_z;
  for (const Part& p : item.parts) {
    const Vector3d rpy(p.rpy_deg.x(), p.rpy_deg.y(), round2(p.rpy_deg.z() + yaw_deg));
    const Vector2d at = xy + yaw * p.position.head<2>();
    Vector3d position(mm(at.x() * 10) / 10, mm(at.y() * 10) / 10, table_z + p.position.z());
    Eigen::Isometry3d T = poseFromRpyDeg(position, rpy);
    const bool upright = rpy.x() == 0 && rpy.y() == 0;
    if (!upright) {
      double low = std::numeric_limits<double>::infinity();
      for (const Vector3d& v : p.points) low = std::min(low, (T.linear() * v).z());
      // The clearance plus the facets' chord error, rounded up to a micrometre.
      position.z() =
          std::ceil((table_z + p.position.z() - low + kRestClearance + kChordError) * 1e6) / 1e6;
      T = poseFromRpyDeg(position, rpy);
    }
    for (const Vector3d& v : p.points) {
      const Vector3d w = T * v;
      extent.extend(w.head<2>());
      out.top = std::max(out.top, w.z());
    }
    out.poses.push_back(T);
    out.rpy_deg.push_back(rpy);
  }
  out.centre = extent.center();
  for (size_t i = 0; i < item.parts.size(); ++i)
    for (const Vector3d& v : item.parts[i].points)
      out.radius = std::max(out.radius, ((out.poses[i] * v).head<2>() - out.centre).norm());
  out.radius += 0.001;  // the facets' chord error, with room
  return out;
}

}  // namespace

GeneratedScene generateScene(const SceneGeneratorOptions& options) {
  Rng rng(options.seed);
  Builder builder(rng, options.ycb_dir);
  GeneratedScene g;
  std::set<std::string> features;

  const double top_z = mm(rng.uniform(-0.02, 0.03));
  std::string table_level;
  json table = {{"top_z", top_z},
                {"center", {0.5, 0.0}},
                {"size", {len(rng, 1.0, 1.4), len(rng, 0.8, 1.0)}},
                {"thickness", 0.04},
                {"material", tableMaterial(rng, &table_level)}};
  features.insert("table:" + table_level);
  const Vector3d ws_min(0.125, -0.30, top_z), ws_max(0.875, 0.30, top_z + 0.225);

  // At least three of the hard recipes, then a mix in which standing objects are common.
  const std::vector<std::string> hard = {"lying", "tilted", "stack",   "mug", "upturned_bowl",
                                         "arch",  "shelf",  "bracket", "rod", "gap"};
  const int count = options.objects > 0 ? options.objects : rng.integer(6, 9);
  std::vector<std::string> recipes;
  for (int i = 0; i < count; ++i) {
    if (i < 3 || rng.chance(0.35)) {
      recipes.push_back(hard[size_t(rng.integer(0, int(hard.size()) - 1))]);
    } else {
      recipes.push_back("upright");
    }
  }
  const int edge_item = rng.chance(0.6) ? rng.integer(0, count - 1) : -1;

  struct Taken {
    Vector2d centre;
    double radius;
  };
  std::vector<Taken> taken;
  json objects = json::array();
  for (int i = 0; i < count; ++i) {
    Item item = builder.make(recipes[size_t(i)]);
    item.edge = i == edge_item;
    std::vector<json> materials;
    for (size_t k = 0; k < item.parts.size(); ++k)
      materials.push_back(objectMaterial(rng, &item.features));
    bool placed = false;
    for (int attempt = 0; attempt < 400 && !placed; ++attempt) {
      const double yaw = round2(rng.uniform(-180, 180));
      // Pose at the origin first to learn the footprint, then shift it into a free spot.
      const Placed probe = pose(item, {0, 0}, yaw, top_z);
      if (probe.top > ws_max.z() - 0.01) break;  // too tall for the workspace at any spot
      const double margin = item.edge ? rng.uniform(0.003, 0.015) : 0.02;
      const double lo_x = ws_min.x() + margin + probe.radius,
                   hi_x = ws_max.x() - margin - probe.radius;
      const double lo_y = ws_min.y() + margin + probe.radius,
                   hi_y = ws_max.y() - margin - probe.radius;
      if (lo_x > hi_x || lo_y > hi_y) break;
      Vector2d c(rng.uniform(lo_x, hi_x), rng.uniform(lo_y, hi_y));
      if (item.edge) {
        // Snap to one of the four edges.
        const int side = rng.integer(0, 3);
        if (side == 0) c.x() = lo_x;
        if (side == 1) c.x() = hi_x;
        if (side == 2) c.y() = lo_y;
        if (side == 3) c.y() = hi_y;
      }
      bool free = true;
      for (const Taken& t : taken)
        free = free && (c - t.centre).norm() >= t.radius + probe.radius + 0.03;
      if (!free) continue;
      const Placed at = pose(item, c - probe.centre, yaw, top_z);
      taken.push_back({at.centre, at.radius});
      for (size_t k = 0; k < item.parts.size(); ++k) {
        const Part& p = item.parts[k];
        const Vector3d t = at.poses[k].translation();
        json o = {{"name", p.name + "_" + std::to_string(i)},
                  {"shape", p.shape},
                  {"position", {t.x(), t.y(), t.z()}},
                  {"rpy_deg", {at.rpy_deg[k].x(), at.rpy_deg[k].y(), at.rpy_deg[k].z()}},
                  {"material", materials[k]}};
        objects.push_back(o);
      }
      if (item.edge) item.features.insert("edge");
      features.insert(item.features.begin(), item.features.end());
      placed = true;
    }
    if (!placed) ++g.dropped;
  }

  g.features.assign(features.begin(), features.end());
  g.meshes = std::move(builder.meshes);
  // Keep only the meshes that placed objects use.
  std::set<std::string> used;
  for (const json& o : objects)
    if (o["shape"]["type"] == "mesh") used.insert(o["shape"]["path"].get<std::string>());
  g.meshes.erase(std::remove_if(g.meshes.begin(), g.meshes.end(),
                                [&](const auto& m) { return !used.count(m.first); }),
                 g.meshes.end());
  g.scene = {{"format", "ngpmpc-scene/1"},
             {"name", "generated-" + std::to_string(options.seed)},
             {"description", "ngpmpc make-scene --seed " + std::to_string(options.seed)},
             {"generator", {{"seed", options.seed}, {"version", 1}, {"features", g.features}}},
             {"table", table},
             {"workspace",
              {{"min", {ws_min.x(), ws_min.y(), ws_min.z()}},
               {"max", {ws_max.x(), ws_max.y(), ws_max.z()}}}},
             {"objects", objects},
             {"environment", {{"walls", true}, {"seed", rng.integer(1, 100000)}}}};
  return g;
}

namespace {

// Wavefront OBJ: text, read by every mesh tool (assimp's binary PLY path crashed on some of
// these meshes in Debian 12's libassimp 5.2).
void writeObj(const std::filesystem::path& path, const TriangleMesh& mesh) {
  std::ofstream out(path);
  if (!out) throw std::runtime_error(path.string() + ": cannot open for writing");
  out << "# ngpmpc make-scene, metres, object frame\n";
  char line[96];
  for (const Eigen::Vector3f& v : mesh.vertices) {
    std::snprintf(line, sizeof line, "v %.9g %.9g %.9g\n", v.x(), v.y(), v.z());
    out << line;
  }
  for (const Eigen::Vector3i& t : mesh.triangles)
    out << "f " << t[0] + 1 << ' ' << t[1] + 1 << ' ' << t[2] + 1 << '\n';
  if (!out) throw std::runtime_error(path.string() + ": write failed");
}

}  // namespace

void writeGeneratedScene(const GeneratedScene& g, const std::filesystem::path& scene_file) {
  const std::filesystem::path dir =
      scene_file.has_parent_path() ? scene_file.parent_path() : std::filesystem::path(".");
  std::filesystem::create_directories(dir);
  for (const auto& [rel, mesh] : g.meshes) {
    std::filesystem::create_directories((dir / rel).parent_path());
    writeObj(dir / rel, mesh);
  }
  const std::filesystem::path tmp = scene_file.string() + ".tmp";
  {
    std::ofstream out(tmp);
    if (!out) throw std::runtime_error(tmp.string() + ": cannot open for writing");
    out << g.scene.dump(2) << "\n";
    if (!out) throw std::runtime_error(tmp.string() + ": write failed");
  }
  std::filesystem::rename(tmp, scene_file);
  loadScene(scene_file);  // what was written must read back
}

std::vector<uint32_t> parseSeedList(const std::string& text) {
  std::vector<uint32_t> seeds;
  size_t start = 0;
  auto number = [&](const std::string& s, const std::string& item) {
    if (s.empty() || s.find_first_not_of("0123456789") != std::string::npos || s.size() > 9)
      throw std::invalid_argument("seed list: \"" + item +
                                  "\" is not a seed or a range A-B of seeds (0 to 999999999)");
    return uint32_t(std::stoul(s));
  };
  while (start <= text.size()) {
    const size_t comma = std::min(text.find(',', start), text.size());
    const std::string item = text.substr(start, comma - start);
    const size_t dash = item.find('-');
    if (dash == std::string::npos) {
      seeds.push_back(number(item, item));
    } else {
      const uint32_t a = number(item.substr(0, dash), item),
                     b = number(item.substr(dash + 1), item);
      if (b < a) throw std::invalid_argument("seed list: \"" + item + "\" ends before it starts");
      if (b - a > 10000)
        throw std::invalid_argument("seed list: \"" + item + "\" spans more than 10001 seeds");
      for (uint32_t s = a; s <= b; ++s) seeds.push_back(s);
    }
    start = comma + 1;
  }
  if (seeds.empty()) throw std::invalid_argument("seed list: empty");
  return seeds;
}

}  // namespace ngpmpc::sim
