// libFuzzer target for the scene reader (ngpmpc-scene/1 JSON, sim::parseScene): any text is
// either a scene or a SceneError naming the field; any other exception, a crash or a sanitizer
// report is a bug. Mesh paths resolve against an empty folder, so a named mesh is a clean
// "missing mesh file" error rather than a disk read.

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "ngpmpc/sim/scene.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    ngpmpc::sim::parseScene(text, "/nonexistent-ngpmpc-fuzz-dir", "fuzz");
  } catch (const ngpmpc::sim::SceneError&) {
  } catch (const std::exception& e) {
    std::fprintf(stderr, "scene reader: not a SceneError: %s\n", e.what());
    std::abort();
  }
  return 0;
}
