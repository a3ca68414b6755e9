// libFuzzer target for the robot loader (RobotModel::load: a URDF read by urdfdom and the sphere
// and limit YAML read by yaml-cpp): any pair of texts is a robot or a std::runtime_error naming
// the file and the field; any other exception, a crash or a sanitizer report is a bug.
//
// Input: the URDF text, a NUL byte, the YAML text.

#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>

#include "ngpmpc/model/robot_model.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::string base = "/tmp/ngpmpc-robot-fuzz-" + std::to_string(::getpid());
  const char* text = reinterpret_cast<const char*>(data);
  const void* nul = std::memchr(text, 0, size);
  const size_t split = nul ? size_t(static_cast<const char*>(nul) - text) : size;
  std::ofstream(base + ".urdf", std::ios::binary | std::ios::trunc).write(text, split);
  std::ofstream(base + ".yaml", std::ios::binary | std::ios::trunc)
      .write(text + std::min(size, split + 1), std::streamsize(size - std::min(size, split + 1)));
  try {
    const ngpmpc::model::RobotModel m =
        ngpmpc::model::RobotModel::load(base + ".urdf", base + ".yaml");
    if (m.dof() <= 0) std::abort();
  } catch (const std::runtime_error&) {
  } catch (const std::exception& e) {
    std::fprintf(stderr, "robot loader: not a runtime_error: %s\n", e.what());
    std::abort();
  }
  return 0;
}
