#pragma once
// Procedural solid textures of the scene format: evaluated at a 3D surface point in the
// object's own frame, so no mesh needs UVs. Appearance only; geometry never depends on them.

#include <Eigen/Core>
#include <cstdint>
#include <string>

namespace ngpmpc::sim {

/// kCharuco: a ChArUco board printed on the object's +z face, centred on its local origin
/// (x along the board's rows, the printed page's up along +y), white around it; drawn by the
/// renderer (OpenCV's aruco), which is why albedo() gives only `color` for it.
enum class TextureKind { kPlain, kChecker, kStripes, kNoise, kWood, kDots, kLabels, kCharuco };

/// Parses a texture name; returns false for an unknown name.
bool parseTexture(const std::string& name, TextureKind* kind);
const char* textureName(TextureKind kind);

struct Material {
  TextureKind texture = TextureKind::kPlain;
  Eigen::Vector3d color{0.6, 0.6, 0.6};   ///< linear RGB in [0, 1]
  Eigen::Vector3d color2{0.2, 0.2, 0.2};  ///< second colour; defaults to a darker `color`
  uint32_t seed = 0;
  /// Strength in [0, 1] of a white specular highlight (0: matte). An optional field of this
  /// project's scene files (`material.specular`), used by the generator for shiny objects.
  double specular = 0.0;
  /// kCharuco: the board (`material.board`: squares [x, y], square and marker sides in metres,
  /// OpenCV's dictionary number).
  int board_squares_x = 5, board_squares_y = 4;
  double board_square_m = 0.03, board_marker_m = 0.022;
  int board_dictionary = 6;
};

/// Linear RGB albedo of `material` at `p` (metres, object frame). Deterministic in the seed.
Eigen::Vector3d albedo(const Material& material, const Eigen::Vector3d& p);

/// Smooth value noise in [0, 1] with unit feature size (exposed for tests).
double valueNoise(const Eigen::Vector3d& p, uint32_t seed);

}  // namespace ngpmpc::sim
