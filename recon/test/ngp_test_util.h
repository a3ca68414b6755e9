#pragma once
// Small scenes and scans for the reconstruction tests.

#include <filesystem>
#include <string>

#include "ngpmpc/sim/scan_render.h"
#include "ngpmpc/sim/scene.h"

namespace ngpmpc::recon::test {

/// A textured sphere of radius 5 cm standing on the table, no room, a 30 x 30 x 15 cm workspace.
/// The table is a 2 cm checker: the scans' views resolve it (a wood texture of 6 mm rings blurred
/// to one colour at 160 x 120, and the field left the table empty).
inline sim::Scene sphereScene() {
  return sim::parseScene(R"({"format": "ngpmpc-scene/1", "name": "sphere",
    "table": {"top_z": 0.0, "center": [0.5, 0.0], "size": [1.2, 0.9], "thickness": 0.04,
              "material": {"texture": "checker", "color": [0.75, 0.6, 0.4], "color2": [0.3, 0.2, 0.12], "seed": 3}},
    "workspace": {"min": [0.35, -0.15, 0.0], "max": [0.65, 0.15, 0.15]},
    "objects": [{"name": "ball", "shape": {"type": "sphere", "radius": 0.05},
                 "position": [0.5, 0.0, 0.0],
                 "material": {"texture": "checker", "color": [0.9, 0.2, 0.1], "color2": [0.1, 0.3, 0.9], "seed": 7}}],
    "environment": {"walls": false}})",
                         ".");
}

/// Renders `views` clean views of the sphere scene at width x height into a fresh folder.
inline std::filesystem::path renderSphereScan(const std::string& name, int views, int width,
                                              int height) {
  const std::filesystem::path dir = std::filesystem::temp_directory_path() / name;
  std::filesystem::remove_all(dir);
  sim::ScanRenderOptions o;
  o.views = views;
  o.trajectory = "orbit";
  o.camera = CameraIntrinsics::fromFov(width, height, 60.0);
  o.render.samples_per_pixel = 16;  // the wood texture aliases badly at one sample
  sim::renderScan(sphereScene(), o, dir);
  return dir / "transforms.json";
}

}  // namespace ngpmpc::recon::test
