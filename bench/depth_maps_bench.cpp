// Times the depth maps of extraction (floater carving and the depth surface) on a saved field:
// the density grid and refined poses that `ngpmpc reconstruct --save-field DIR` (and every
// eval-suite scene, in seed-N/recon/field) writes.
//
//   depth_maps_bench FIELD_DIR [repeats] [out.bin]
//
// Prints the time of each repetition, the rays that crossed the grid and the share that hit a
// surface. out.bin gets the maps as float32 ranges (m, infinity where no surface), view after
// view, to compare two builds' maps.

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>

#include "bench_util.h"
#include "ngpmpc/common/transforms_json.h"
#include "ngpmpc/recon/extraction.h"
#include "ngpmpc/recon/extraction_options.h"
#include "ngpmpc/recon/saved_field.h"

using namespace ngpmpc;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s FIELD_DIR [repeats] [out.bin]\n", argv[0]);
    return 2;
  }
  const std::filesystem::path dir = argv[1];
  const int repeats = argc > 2 ? std::atoi(argv[2]) : 3;
  if (repeats < 1 || repeats > 100) {
    std::fprintf(stderr, "repeats must be in [1, 100], got %s\n", argv[2]);
    return 2;
  }
  bench::printMachine("depth_maps_bench");
  DenseGrid density;
  std::vector<Eigen::Isometry3d> poses;
  recon::loadField(dir, &density, &poses);
  const CameraIntrinsics camera = readTransformsJson(dir / "poses.json").intrinsics;
  const recon::ExtractionOptions o;
  const Eigen::Vector3i n = density.spec().dims;
  std::printf("field: %s, %d x %d x %d voxels, %zu views, maps at %.2f of %d x %d\n", dir.c_str(),
              n.x(), n.y(), n.z(), poses.size(), o.depth_map_scale, camera.width, camera.height);
  recon::DepthMaps maps;
  for (int r = 0; r < repeats; ++r) {
    const double s = bench::seconds([&] {
      maps = recon::renderDepthMaps(density, camera, poses, o.depth_map_scale,
                                    o.surface_transmittance);
    });
    std::printf("repeat %d: %.3f s\n", r + 1, s);
    std::fflush(stdout);
  }
  int64_t pixels = 0, hits = 0;
  double sum = 0;
  for (const std::vector<float>& m : maps.range_m)
    for (const float x : m) {
      ++pixels;
      if (std::isfinite(x)) ++hits, sum += x;
    }
  std::printf("pixels %lld, surface hit by %lld (%.1f %%), mean range %.4f m\n", (long long)pixels,
              (long long)hits, 100.0 * double(hits) / double(pixels),
              hits ? sum / double(hits) : 0.0);
  if (argc > 3) {
    std::ofstream out(argv[3], std::ios::binary | std::ios::trunc);
    for (const std::vector<float>& m : maps.range_m)
      out.write(reinterpret_cast<const char*>(m.data()), std::streamsize(m.size() * 4));
    if (!out) {
      std::fprintf(stderr, "%s: write failed\n", argv[3]);
      return 1;
    }
  }
  return 0;
}
