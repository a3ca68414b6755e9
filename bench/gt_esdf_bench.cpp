// Ground truth on the 6.75 M-point Table I grid of each bundled scene, on all cores and on one.
// Usage: gt_esdf_bench [SCENE.json ...]   (default: the three bundled scenes)

#include <tbb/global_control.h>

#include <vector>

#include "bench_util.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"

int main(int argc, char** argv) {
  using namespace ngpmpc;
  bench::printMachine("gt_esdf_bench: exact ground truth on the 300 x 250 x 90 metric grid");
  std::vector<std::string> scenes;
  for (int i = 1; i < argc; ++i) scenes.push_back(argv[i]);
  if (scenes.empty())
    for (int n = 1; n <= 3; ++n)
      scenes.push_back(std::string(NGPMPC_SOURCE_DIR) + "/sim/scenes/tabletop-" +
                       std::to_string(n) + ".json");
  std::printf("%-12s %10s %12s %12s %14s %10s\n", "scene", "points", "all cores s", "1 thread s",
              "Mpoints/s all", "speed-up");
  for (const std::string& path : scenes) {
    const sim::Scene scene = sim::loadScene(path);
    const sim::GroundTruth gt(scene);
    const GridSpec spec = sim::metricGrid(scene);
    DenseGrid grid;
    const double all = bench::seconds([&] { grid = gt.evaluate(spec); });
    double one;
    {
      tbb::global_control limit(tbb::global_control::max_allowed_parallelism, 1);
      one = bench::seconds([&] { grid = gt.evaluate(spec); });
    }
    std::printf("%-12s %10lld %12.2f %12.2f %14.2f %10.2f\n", scene.name.c_str(),
                (long long)spec.size(), all, one, spec.size() / all / 1e6, one / all);
  }
  return 0;
}
