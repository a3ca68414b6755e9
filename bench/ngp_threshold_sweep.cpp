// Chooses the surface density of marching cubes by measurement: trains once on a scan of a
// bundled scene, then extracts mesh and ESDF at several density thresholds and scores each with
// the Table I metrics against the exact ground truth.
//
//   ngp_threshold_sweep SCENE.json DIR/transforms.json [iterations] [thresholds...]
//   environment: NGP_SWEEP_PLOTS=DIR (slices), NGP_SWEEP_NO_POSES=1, NGP_SWEEP_POSE_LR=RATE,
//   NGP_SWEEP_DISTORTION=WEIGHT, NGP_SWEEP_UNOBSERVED=both

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "bench_util.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/server/extraction.h"
#include "ngpmpc/server/reconstruct.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"
#include "ngpmpc/sim/plots.h"

using namespace ngpmpc;

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s SCENE.json DIR/transforms.json [iterations] [thresholds...]\n",
                 argv[0]);
    return 2;
  }
  bench::printMachine("ngp_threshold_sweep");
  Progress::setEnabled(false);
  const sim::Scene scene = sim::loadScene(argv[1]);
  const ScanDataset dataset = readTransformsJson(argv[2]);
  server::TrainingData data = server::loadTrainingData(argv[2], dataset);
  const CameraIntrinsics camera = data.intrinsics;
  server::TrainerConfig config;
  if (argc > 3) config.iterations = std::atoi(argv[3]);
  // NGP_SWEEP_NO_POSES=1 keeps the given poses, NGP_SWEEP_POSE_LR sets their learning rate;
  // NGP_SWEEP_PLOTS=DIR writes an SDF slice per threshold.
  if (const char* e = std::getenv("NGP_SWEEP_NO_POSES"); e && *e == '1')
    config.refine_poses = false;
  const char* plots = std::getenv("NGP_SWEEP_PLOTS");
  if (const char* e = std::getenv("NGP_SWEEP_POSE_LR")) config.pose_learning_rate = std::atof(e);
  if (const char* e = std::getenv("NGP_SWEEP_DISTORTION")) config.distortion_weight = std::atof(e);
  std::vector<double> thresholds;
  for (int i = 4; i < argc; ++i) thresholds.push_back(std::atof(argv[i]));
  if (thresholds.empty()) thresholds = {5, 10, 20, 50, 100, 200};
  const Eigen::AlignedBox3d ws(scene.workspace_min, scene.workspace_max);
  auto trainer =
      server::makeCpuTrainer(config, std::move(data), server::SceneBox::aroundWorkspace(ws));
  const double train_s = bench::seconds([&] {
    for (int i = 0; i < config.iterations; ++i) trainer->step();
  });
  std::printf("%s: %d iterations in %.1f s, train psnr %.2f dB\n", scene.name.c_str(),
              config.iterations, train_s, trainer->stats().psnr);
  // With the renderer's exact poses beside the scan: how far the given and the refined poses are
  // from the truth.
  const std::filesystem::path truth_path =
      std::filesystem::path(argv[2]).parent_path() / "transforms_true.json";
  if (std::filesystem::exists(truth_path)) {
    const ScanDataset truth = readTransformsJson(truth_path);
    const std::vector<Eigen::Isometry3d> refined = trainer->refinedPoses();
    double given_t = 0, given_r = 0, ref_t = 0, ref_r = 0;
    for (size_t n = 0; n < refined.size(); ++n) {
      const Eigen::Isometry3d& T = truth.frames[n].T_base_camera;
      const Eigen::Isometry3d eg = T.inverse() * dataset.frames[n].T_base_camera;
      const Eigen::Isometry3d er = T.inverse() * refined[n];
      given_t += eg.translation().norm();
      given_r += Eigen::AngleAxisd(eg.linear()).angle();
      ref_t += er.translation().norm();
      ref_r += Eigen::AngleAxisd(er.linear()).angle();
    }
    const double k = 1.0 / double(refined.size());
    std::printf("pose error against the truth: given %.2f mm %.3f deg, refined %.2f mm %.3f deg\n",
                1e3 * given_t * k, given_r * k * 180 / M_PI, 1e3 * ref_t * k,
                ref_r * k * 180 / M_PI);
  }
  const GridSpec spec = sim::metricGrid(scene);
  const sim::GroundTruth gt(scene);
  const DenseGrid truth = gt.evaluate(spec, nullptr);
  std::printf(
      "| threshold (1/m) | collision_pct | misclassification_pct | mean_l1_cm | max_l1_cm | "
      "unobserved |\n");
  std::printf("| --- | --- | --- | --- | --- | --- |\n");
  // NGP_SWEEP_UNOBSERVED=both also scores every threshold with unobserved space free.
  const char* unobserved = std::getenv("NGP_SWEEP_UNOBSERVED");
  const bool both = unobserved && std::string(unobserved) == "both";
  for (int run = 0; run < (both ? 2 : 1) * int(thresholds.size()); ++run) {
    const double thr = thresholds[size_t(run) % thresholds.size()];
    server::ExtractionOptions eo;
    eo.density_threshold = thr;
    eo.unobserved_free = run >= int(thresholds.size());
    const server::ExtractionResult r =
        server::extractGeometry(*trainer, camera, trainer->refinedPoses(), spec, ws, eo);
    const sim::EsdfMetrics m = sim::computeEsdfMetrics(truth, r.esdf);
    if (plots) {
      std::filesystem::create_directories(plots);
      for (double z : {0.01, 0.07})
        sim::plotSdfSlice(gt, r.esdf,
                          std::filesystem::path(plots) / ("slice_" + std::to_string(int(thr)) +
                                                          (eo.unobserved_free ? "_free_" : "_") +
                                                          std::to_string(int(z * 100)) + "cm.png"),
                          z);
    }
    std::printf(
        "| %.1f%s | %.3f | %.3f | %.3f | %.3f | %.2f %% |\n", thr,
        eo.unobserved_free ? " (unobserved free)" : "", m.collision_pct, m.misclassification_pct,
        m.mean_l1_cm, m.max_l1_cm,
        100.0 * double(r.unobserved_voxels) / double(std::max<int64_t>(1, r.density_voxels)));
    std::fflush(stdout);
  }
  return 0;
}
