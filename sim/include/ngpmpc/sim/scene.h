#pragma once
// The tabletop scene (`ngpmpc-scene/1`, spec/scene-format.md): table, objects, room and the
// workspace box, all in the robot base frame (metres, +z up).

#include <Eigen/Geometry>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

#include "ngpmpc/sim/shape.h"
#include "ngpmpc/sim/texture.h"

namespace ngpmpc::sim {

/// A scene file that does not follow the format. The message starts with the file, then the
/// JSON path of the offending field (for example `objects[2].shape.radius`), then the problem.
class SceneError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct Table {
  double top_z = 0.0;
  Eigen::Vector2d center{0.5, 0.0};
  Eigen::Vector2d size{1.2, 0.9};
  double thickness = 0.04;
  Material material;
  /// The table's solid as an axis-aligned box in the base frame.
  Eigen::AlignedBox3d box() const;
};

struct SceneObject {
  std::string name;
  ShapePtr shape;
  Eigen::Isometry3d T_base_object = Eigen::Isometry3d::Identity();
  Material material;
  /// True when the object stands upright with its base on the table top, inside the table's
  /// extent: its base face is then glued to the table (see Shape::signedDistance).
  bool on_table = false;
  /// Index of the object this one stands on (-1 if none): an upright box or cylinder whose
  /// base lies on the flat top face of another upright box or cylinder, within that face. Its
  /// base is then glued to that top face, which stops being surface under its footprint.
  int resting_on = -1;
  /// Indices of the objects resting on this one's top face.
  std::vector<int> supports;
  /// World-frame bounds of the solid.
  Eigen::AlignedBox3d bounds_base;

  /// True when the base face is glued to the table or to a supporting object.
  bool gluedBase() const { return on_table || resting_on >= 0; }
};

/// The footprint of an upright box or cylinder: a rectangle (`half` extents, rotated by `yaw`
/// about z) or a disc (`radius`) around `centre` in the base frame's x-y plane, and the heights
/// of its base and top faces.
struct Footprint {
  bool disc = false;
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  double yaw = 0.0;
  Eigen::Vector2d half = Eigen::Vector2d::Zero();
  double radius = 0.0;
  double base_z = 0.0, top_z = 0.0;

  /// Whether a point of the x-y plane lies in the footprint (with `margin` of slack).
  bool contains(const Eigen::Vector2d& p, double margin = 0.0) const;
  /// Distance from a point inside the footprint to its boundary.
  double depthInside(const Eigen::Vector2d& p) const;
  /// Whether every point of `other` lies inside this footprint.
  bool encloses(const Footprint& other) const;
};

/// The footprint of `object` if it is an upright box or cylinder; false otherwise.
bool uprightFootprint(const SceneObject& object, Footprint* footprint);

struct Scene {
  std::string name;
  std::filesystem::path file;  ///< where it was read from ("" if built in code)
  Table table;
  Eigen::Vector3d workspace_min{0.125, -0.30, 0.0};
  Eigen::Vector3d workspace_max{0.875, 0.30, 0.225};
  std::vector<SceneObject> objects;
  bool walls = false;
  uint32_t environment_seed = 0;

  /// Adds an object, computing its derived fields (on_table, resting_on, supports,
  /// bounds_base) for it and for the objects it rests on or carries.
  void addObject(std::string name, ShapePtr shape, const Eigen::Isometry3d& T_base_object,
                 const Material& material);
};

/// Reads and validates a scene file. Throws SceneError (see above) for any deviation from the
/// format: wrong `format`, missing or mistyped fields, unknown shapes or textures, sizes that
/// are not positive and finite, missing mesh files, an empty workspace.
Scene loadScene(const std::filesystem::path& path);
/// The same from JSON text; relative mesh paths are resolved against `base_dir`.
Scene parseScene(const std::string& json_text, const std::filesystem::path& base_dir,
                 const std::string& source_name = "scene");

/// Pose from position and roll-pitch-yaw in degrees (fixed axes x, then y, then z).
Eigen::Isometry3d poseFromRpyDeg(const Eigen::Vector3d& position, const Eigen::Vector3d& rpy_deg);

}  // namespace ngpmpc::sim
