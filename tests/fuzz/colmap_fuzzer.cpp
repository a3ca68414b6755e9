// libFuzzer target for the COLMAP model reader (readColmapModel: cameras, images, points3D, text
// or binary, what `ngpmpc colmap --model` imports) and the conversion to a dataset. The input's
// first byte picks the format, the next two where it is cut into the three files. Any input is
// a model or a std::runtime_error; any other exception, a crash or a sanitizer report is a bug.

#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

#include "ngpmpc/common/colmap_model.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 3) return 0;
  static const std::filesystem::path dir =
      std::filesystem::temp_directory_path() / ("ngpmpc-colmap-fuzz-" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  const bool text = data[0] % 2 == 0;
  const size_t n = size - 3;
  const size_t a = n * data[1] / 255, b = a + (n - a) * data[2] / 255;
  const uint8_t* body = data + 3;
  const auto write = [&](const char* name, size_t from, size_t to) {
    std::ofstream out(dir / (std::string(name) + (text ? ".txt" : ".bin")), std::ios::binary);
    out.write(reinterpret_cast<const char*>(body + from), std::streamsize(to - from));
  };
  write("cameras", 0, a);
  write("images", a, b);
  write("points3D", b, n);
  try {
    const ngpmpc::ColmapModel m = ngpmpc::readColmapModel(dir);
    if (!m.images.empty()) {
      const ngpmpc::ScanDataset d = ngpmpc::colmapToDataset(m, "images");
      if (d.frames.size() != m.images.size()) std::abort();
    }
  } catch (const std::runtime_error&) {
  } catch (const std::exception& e) {
    std::fprintf(stderr, "colmap reader: not a runtime_error: %s\n", e.what());
    std::abort();
  }
  return 0;
}
