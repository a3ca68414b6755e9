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
  /// World-frame bounds of the solid.
  Eigen::AlignedBox3d bounds_base;
};

struct Scene {
  std::string name;
  std::filesystem::path file;  ///< where it was read from ("" if built in code)
  Table table;
  Eigen::Vector3d workspace_min{0.125, -0.30, 0.0};
  Eigen::Vector3d workspace_max{0.875, 0.30, 0.225};
  std::vector<SceneObject> objects;
  bool walls = false;
  uint32_t environment_seed = 0;

  /// Adds an object, computing its derived fields (on_table, bounds_base).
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
