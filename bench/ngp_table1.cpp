// The seed paper's Table I for one scene: one training run of the largest budget, with the mesh
// and ESDF extracted and scored against the exact ground truth when the run passes each smaller
// budget (snapshots of one run, so the learning-rate schedule is that of the largest budget).
// For a scene with objects named bottle_left and bottle_right it also reports whether the gap
// between them is free in the reconstruction at every height from 1 to 12 cm.
//
//   ngp_table1 SCENE.json DIR/transforms.json BUDGET [BUDGET...]

#include <algorithm>
#include <cstdlib>
#include <vector>

#include "bench_util.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/server/extraction.h"
#include "ngpmpc/server/reconstruct.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"

using namespace ngpmpc;

int main(int argc, char** argv) {
  if (argc < 4) {
    std::fprintf(stderr, "usage: %s SCENE.json DIR/transforms.json BUDGET [BUDGET...]\n", argv[0]);
    return 2;
  }
  bench::printMachine("ngp_table1");
  Progress::setEnabled(false);
  const sim::Scene scene = sim::loadScene(argv[1]);
  const ScanDataset dataset = readTransformsJson(argv[2]);
  server::TrainingData data = server::loadTrainingData(argv[2], dataset);
  const CameraIntrinsics camera = data.intrinsics;
  std::vector<int> budgets;
  for (int i = 3; i < argc; ++i) budgets.push_back(std::atoi(argv[i]));
  std::sort(budgets.begin(), budgets.end());
  server::TrainerConfig config;
  config.iterations = budgets.back();
  const Eigen::AlignedBox3d ws(scene.workspace_min, scene.workspace_max);
  auto trainer =
      server::makeCpuTrainer(config, std::move(data), server::SceneBox::aroundWorkspace(ws));
  const GridSpec spec = sim::metricGrid(scene);
  const DenseGrid truth = sim::GroundTruth(scene).evaluate(spec, nullptr);
  const sim::SceneObject *left = nullptr, *right = nullptr;
  for (const sim::SceneObject& o : scene.objects) {
    if (o.name == "bottle_left") left = &o;
    if (o.name == "bottle_right") right = &o;
  }
  std::printf(
      "| scene | iterations | collision_pct | misclassification_pct | mean_l1_cm | max_l1_cm "
      "| time_s | bottles_gap_min_cm |\n| --- | --- | --- | --- | --- | --- | --- | --- |\n");
  double train_s = 0;
  int done = 0;
  for (int budget : budgets) {
    train_s += bench::seconds([&] {
      for (; done < budget; ++done) trainer->step();
    });
    server::ExtractionResult r;
    const double extract_s = bench::seconds([&] {
      r = server::extractGeometry(*trainer, camera, trainer->refinedPoses(), spec, ws,
                                  server::ExtractionOptions{});
    });
    const sim::EsdfMetrics m = sim::computeEsdfMetrics(truth, r.esdf);
    std::string gap = "";
    if (left && right) {
      const Eigen::Vector3d mid =
          0.5 * (left->T_base_object.translation() + right->T_base_object.translation());
      double lowest = 1e9;
      for (double z = 0.01; z <= 0.12; z += 0.0025)
        lowest = std::min(lowest, double(r.esdf.sample(Eigen::Vector3d(mid.x(), mid.y(), z))));
      gap = std::to_string(100 * lowest);
    }
    std::printf("| %s | %d | %.3f | %.3f | %.3f | %.3f | %.0f | %s |\n", scene.name.c_str(), budget,
                m.collision_pct, m.misclassification_pct, m.mean_l1_cm, m.max_l1_cm,
                train_s + extract_s, gap.c_str());
    std::fflush(stdout);
  }
  return 0;
}
