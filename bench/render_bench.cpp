// Renderer speed: wrist views of bundled scene 1 at 640 x 480, on all cores and on one.
// Usage: render_bench [VIEWS]   (default 12)

#include <tbb/global_control.h>

#include <cstdlib>

#include "bench_util.h"
#include "ngpmpc/sim/renderer.h"
#include "ngpmpc/sim/trajectory.h"

int main(int argc, char** argv) {
  using namespace ngpmpc;
  const int views = argc > 1 ? std::max(1, std::atoi(argv[1])) : 12;
  bench::printMachine("render_bench: Embree renderer, 640 x 480 wrist views of tabletop-1");
  const sim::Scene scene =
      sim::loadScene(std::string(NGPMPC_SOURCE_DIR) + "/sim/scenes/tabletop-1.json");
  sim::WristTrajectoryOptions w;
  w.views = views;
  const auto poses = sim::wristTrajectory(scene, w);
  const CameraIntrinsics k = CameraIntrinsics::fromFov(640, 480, 65);
  std::printf("%-6s %-8s %10s %10s %12s\n", "spp", "threads", "views/s", "Mrays/s", "s/view");
  for (int spp : {1, 4}) {
    sim::RenderOptions o;
    o.samples_per_pixel = spp;
    const sim::Renderer renderer(scene, o);
    for (int threads : {0, 1}) {
      std::unique_ptr<tbb::global_control> limit;
      if (threads)
        limit =
            std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, 1);
      const double s = bench::seconds([&] {
        for (const auto& T : poses) renderer.render(k, T);
      });
      // Camera rays (centre + spp when supersampling) plus one shadow ray for each shaded hit.
      const double rays = double(views) * k.width * k.height * (spp > 1 ? spp + 1 : 1) * 2;
      std::printf("%-6d %-8s %10.2f %10.1f %12.3f\n", spp, threads ? "1" : "all", views / s,
                  rays / s / 1e6, s / views);
    }
  }
  std::printf("# scene triangles: %zu\n", sim::Renderer(scene).triangleCount());
  return 0;
}
