// The seed paper's Table I for one scene: one training run per iteration budget (each with its
// own schedule, as `ngpmpc reconstruct --iterations N` would train), with the mesh and ESDF
// extracted at the default settings and scored against the exact ground truth.
// For a scene with objects named bottle_left and bottle_right it also reports whether the gap
// between them is free in the reconstruction at every height from 1 to 12 cm.
//
//   ngp_table1 SCENE.json DIR/transforms.json BUDGET [BUDGET...]
//
// NGP_TABLE1_SAVE=DIR keeps each budget's density grid, refined poses and training time under
// DIR/BUDGET; NGP_TABLE1_FROM=DIR scores those again without training (for example after a
// change of the extraction's defaults), with the saved training time.

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <vector>

#include "bench_util.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/recon/extraction.h"
#include "ngpmpc/recon/reconstruct.h"
#include "ngpmpc/recon/saved_field.h"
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
  const char* save = std::getenv("NGP_TABLE1_SAVE");
  const char* from = std::getenv("NGP_TABLE1_FROM");
  std::vector<int> budgets;
  for (int i = 3; i < argc; ++i) budgets.push_back(std::atoi(argv[i]));
  const Eigen::AlignedBox3d ws(scene.workspace_min, scene.workspace_max);
  const recon::TrainingData data = recon::loadTrainingData(argv[2], dataset);
  const CameraIntrinsics camera = data.intrinsics;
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
  for (int budget : budgets) {
    const std::filesystem::path dir =
        std::filesystem::path(from ? from : (save ? save : ".")) / std::to_string(budget);
    recon::ExtractionResult r;
    double train_s = 0, extract_s = 0;
    const recon::ExtractionOptions defaults;
    if (from) {
      DenseGrid density;
      std::vector<Eigen::Isometry3d> poses;
      recon::loadField(dir, &density, &poses);
      std::ifstream(dir / "train_seconds.txt") >> train_s;
      extract_s = bench::seconds([&] {
        r = recon::extractFromDensity(std::move(density), camera, poses, spec, ws, defaults);
      });
    } else {
      recon::TrainerConfig config;
      config.iterations = budget;
      auto trainer = recon::makeCpuTrainer(config, recon::TrainingData(data),
                                           recon::SceneBox::aroundWorkspace(ws));
      train_s = bench::seconds([&] {
        for (int i = 0; i < budget; ++i) trainer->step();
      });
      extract_s = bench::seconds([&] {
        DenseGrid density =
            recon::sampleDensity(*trainer, recon::densityGridSpec(spec, ws, defaults));
        if (save) recon::saveField(dir, density, dataset, trainer->refinedPoses());
        r = recon::extractFromDensity(std::move(density), camera, trainer->refinedPoses(), spec, ws,
                                      defaults);
      });
      if (save) std::ofstream(dir / "train_seconds.txt") << train_s << "\n";
    }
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
