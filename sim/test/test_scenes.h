#pragma once
// Small scenes built in code for the sim tests.

#include <string>

#include "ngpmpc/sim/scene.h"

namespace ngpmpc::sim::test {

/// A scene file's text with the given objects array (JSON) on the default table.
inline std::string sceneJson(const std::string& objects, bool walls = false) {
  return R"({"format": "ngpmpc-scene/1", "name": "t",
    "table": {"top_z": 0.0, "center": [0.5, 0.0], "size": [1.2, 0.9], "thickness": 0.04},
    "workspace": {"min": [0.125, -0.30, 0.0], "max": [0.875, 0.30, 0.225]},
    "objects": )" +
         objects + R"(, "environment": {"walls": )" + (walls ? "true" : "false") + "}}";
}

inline Scene sceneWith(const std::string& objects, bool walls = false) {
  return parseScene(sceneJson(objects, walls), ".");
}

inline std::string bundledScene(int n) {
  return std::string(NGPMPC_SOURCE_DIR) + "/sim/scenes/tabletop-" + std::to_string(n) + ".json";
}

}  // namespace ngpmpc::sim::test
