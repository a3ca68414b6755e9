#pragma once
// Procedural solid textures of the scene format: evaluated at a 3D surface point in the
// object's own frame, so no mesh needs UVs. Appearance only; geometry never depends on them.

#include <Eigen/Core>
#include <cstdint>
#include <string>

namespace ngpmpc::sim {

enum class TextureKind { kPlain, kChecker, kStripes, kNoise, kWood, kDots, kLabels };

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
};

/// Linear RGB albedo of `material` at `p` (metres, object frame). Deterministic in the seed.
Eigen::Vector3d albedo(const Material& material, const Eigen::Vector3d& p);

/// Smooth value noise in [0, 1] with unit feature size (exposed for tests).
double valueNoise(const Eigen::Vector3d& p, uint32_t seed);

}  // namespace ngpmpc::sim
