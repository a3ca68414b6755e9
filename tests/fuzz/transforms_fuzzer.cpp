// libFuzzer target for the transforms.json reader (readTransformsJson, the dataset format of
// instant-ngp that `reconstruct` reads): any text is a dataset or a std::runtime_error naming
// the file and the field; any other exception, a crash or a sanitizer report is a bug.

#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>

#include "ngpmpc/common/transforms_json.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::string path =
      "/tmp/ngpmpc-transforms-fuzz-" + std::to_string(::getpid()) + ".json";
  {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(data), std::streamsize(size));
  }
  try {
    const ngpmpc::ScanDataset d = ngpmpc::readTransformsJson(path);
    if (d.frames.empty() || d.intrinsics.width <= 0 || d.intrinsics.height <= 0) std::abort();
  } catch (const std::runtime_error&) {
  } catch (const std::exception& e) {
    std::fprintf(stderr, "transforms reader: not a runtime_error: %s\n", e.what());
    std::abort();
  }
  return 0;
}
