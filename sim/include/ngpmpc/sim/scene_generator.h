#pragma once
// Random tabletop scenes (`ngpmpc make-scene`), deterministic per seed, drawn so that a set of
// seeds covers what the bundled scenes do not: objects lying on their side or tilted, objects
// stacked on others, overhangs (mug handles, an upturned bowl, an arch, a shelf on legs, a
// bracket), thin rods, gaps of 1-2 cm, objects at the workspace's edges, untextured, dark and
// shiny materials, and table textures from strong to nearly plain.
//
// The ground truth stays exact (see GroundTruth): objects never overlap; every contact over an
// area is a base glued to the table or to the top face of an upright box or cylinder, and every
// other resting object touches only along lines or points, kept `kRestClearance` above its
// support. Compound shapes (arch, shelf, bracket, upturned bowl) and recentred YCB meshes are
// written as PLY files beside the scene, so the file stays within `ngpmpc-scene/1`.
//
// Split: seeds 1-30 are the tuning set, 1001-1006 the validation set (docs/SCENE_GENERATOR.md).

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "ngpmpc/common/triangle_mesh.h"

namespace ngpmpc::sim {

struct SceneGeneratorOptions {
  uint32_t seed = 1;
  int objects = 0;  ///< placements to attempt (a stack or a gap pair counts once); 0: 6 to 9
  /// Folder of YCB meshes (OBJ); empty: the shared data folder beside the source tree.
  std::filesystem::path ycb_dir;
};

/// The clearance under resting objects that touch their support only along lines or points.
constexpr double kRestClearance = 1e-4;

struct GeneratedScene {
  nlohmann::json scene;  ///< the `ngpmpc-scene/1` document
  /// Meshes the document names, by their path relative to the scene file.
  std::vector<std::pair<std::string, TriangleMesh>> meshes;
  /// What the scene covers (for example "stacked", "lying", "overhang", "thin", "gap", "edge",
  /// "untextured", "dark", "shiny", "ycb", "table:plain"), each once.
  std::vector<std::string> features;
  int dropped = 0;  ///< placements that found no free spot
};

/// Draws the scene of `options.seed`. Throws std::runtime_error if the YCB folder is unreadable.
GeneratedScene generateScene(const SceneGeneratorOptions& options);

/// Writes the scene to `scene_file` and its meshes beside it (creating folders), then reads it
/// back with the scene reader to prove it valid.
void writeGeneratedScene(const GeneratedScene& scene, const std::filesystem::path& scene_file);

/// Parses "1-30", "1001-1006", "3,5,9-12" into seeds; throws std::invalid_argument naming the
/// offending item.
std::vector<uint32_t> parseSeedList(const std::string& text);

}  // namespace ngpmpc::sim
