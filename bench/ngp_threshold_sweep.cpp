// Chooses the surface density of marching cubes by measurement: trains once on a scan of a
// bundled scene, then extracts mesh and ESDF at several density thresholds and scores each with
// the Table I metrics against the exact ground truth.
//
//   ngp_threshold_sweep SCENE.json DIR/transforms.json [iterations] [thresholds...]
//   environment: NGP_SWEEP_PLOTS=DIR (slices), NGP_SWEEP_TRAIN="name=value;name=value" (trainer
//   parameters by their names in recon::trainerParameters(), "hash.NAME" for the encoding's,
//   e.g. "refine_poses=false;sparsity_weight=1e-4"), NGP_SWEEP_SEED=N, NGP_SWEEP_UNOBSERVED=both,
//   NGP_SWEEP_TRANSMITTANCE=T1,T2,... (depth-map surfaces scored, default 0.5; "none" for none),
//   NGP_SWEEP_SET="name=value;name=value" (extraction parameters of every row, by their names in
//   recon::extractionParameters(), range-checked), NGP_SWEEP_VARY="name=v1,v2;name2=v1" (one
//   more row per value beside each density threshold, e.g. "roof_fill_density=3,5,10"),
//   NGP_SWEEP_SAVE=DIR (the density grid and refined poses after training),
//   NGP_SWEEP_FROM=DIR (score those instead of training), NGP_SWEEP_CONTROL=PAIRS (Table II on
//   each row's ESDF: success, penetration, and how many runs found a guide; with
//   NGP_SWEEP_CONTROL_RUNS=1 every failed run), NGP_SWEEP_WRITE=DIR (each row's ESDF and field)

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "bench_util.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/recon/extraction.h"
#include "ngpmpc/recon/reconstruct.h"
#include "ngpmpc/recon/saved_field.h"
#include "ngpmpc/robot/esdf_map.h"
#include "ngpmpc/sim/control_eval.h"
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
  recon::TrainingData data = recon::loadTrainingData(argv[2], dataset);
  const CameraIntrinsics camera = data.intrinsics;
  recon::TrainerConfig config;
  if (argc > 3) config.iterations = std::atoi(argv[3]);
  // NGP_SWEEP_TRAIN="name=value;...": trainer parameters by their names in
  // recon::trainerParameters() ("hash.NAME" for recon::hashEncodingParameters()), range-checked;
  // NGP_SWEEP_SEED=N; NGP_SWEEP_PLOTS=DIR writes an SDF slice per threshold.
  for (const auto& [name, values] : bench::parameterList(std::getenv("NGP_SWEEP_TRAIN"))) {
    if (name.rfind("hash.", 0) == 0)
      setParameter(recon::hashEncodingParameters(), config.hash, name.substr(5), values.at(0));
    else
      setParameter(recon::trainerParameters(), config, name, values.at(0));
  }
  if (const char* e = std::getenv("NGP_SWEEP_SEED")) config.seed = std::strtoull(e, nullptr, 10);
  const char* plots = std::getenv("NGP_SWEEP_PLOTS");
  std::vector<double> thresholds;
  for (int i = 4; i < argc; ++i) thresholds.push_back(std::atof(argv[i]));
  if (thresholds.empty()) thresholds = {10, 30, 100};
  std::vector<double> transmittances = {0.5};
  // A comma-separated list of numbers ("none": empty).
  auto numbers = [](const char* text) {
    std::vector<double> out;
    for (std::string rest = text; !rest.empty() && rest != "none";) {
      const size_t comma = rest.find(',');
      out.push_back(std::atof(rest.substr(0, comma).c_str()));
      rest = comma == std::string::npos ? "" : rest.substr(comma + 1);
    }
    return out;
  };
  if (const char* e = std::getenv("NGP_SWEEP_TRANSMITTANCE")) transmittances = numbers(e);
  const Eigen::AlignedBox3d ws(scene.workspace_min, scene.workspace_max);
  const GridSpec spec = sim::metricGrid(scene);
  const recon::ExtractionOptions defaults;
  DenseGrid density;
  std::vector<Eigen::Isometry3d> poses;
  if (const char* from = std::getenv("NGP_SWEEP_FROM")) {
    recon::loadField(from, &density, &poses);
    std::printf("%s: density grid and poses from %s\n", scene.name.c_str(), from);
  } else {
    auto trainer =
        recon::makeCpuTrainer(config, std::move(data), recon::SceneBox::aroundWorkspace(ws));
    const double train_s = bench::seconds([&] {
      for (int i = 0; i < config.iterations; ++i) trainer->step();
    });
    std::printf("%s: %d iterations in %.1f s, train psnr %.2f dB, mean |log exposure| %.4f\n",
                scene.name.c_str(), config.iterations, train_s, trainer->stats().psnr,
                trainer->stats().mean_abs_log_exposure);
    poses = trainer->refinedPoses();
    density = recon::sampleDensity(*trainer, recon::densityGridSpec(spec, ws, defaults));
    if (const char* save = std::getenv("NGP_SWEEP_SAVE"))
      recon::saveField(save, density, dataset, poses);
  }
  // With the renderer's exact poses beside the scan: how far the given and the refined poses are
  // from the truth.
  const std::filesystem::path truth_path =
      std::filesystem::path(argv[2]).parent_path() / "transforms_true.json";
  if (std::filesystem::exists(truth_path)) {
    const ScanDataset truth = readTransformsJson(truth_path);
    double given_t = 0, given_r = 0, ref_t = 0, ref_r = 0;
    for (size_t n = 0; n < poses.size(); ++n) {
      const Eigen::Isometry3d& T = truth.frames[n].T_base_camera;
      const Eigen::Isometry3d eg = T.inverse() * dataset.frames[n].T_base_camera;
      const Eigen::Isometry3d er = T.inverse() * poses[n];
      given_t += eg.translation().norm();
      given_r += Eigen::AngleAxisd(eg.linear()).angle();
      ref_t += er.translation().norm();
      ref_r += Eigen::AngleAxisd(er.linear()).angle();
    }
    const double k = 1.0 / double(poses.size());
    std::printf("pose error against the truth: given %.2f mm %.3f deg, refined %.2f mm %.3f deg\n",
                1e3 * given_t * k, given_r * k * 180 / M_PI, 1e3 * ref_t * k,
                ref_r * k * 180 / M_PI);
  }
  const sim::GroundTruth gt(scene);
  const DenseGrid truth = gt.evaluate(spec, nullptr);
  // NGP_SWEEP_DEPTH_CHECK=1: where the depth maps' surfaces lie against the truth, by the exact
  // signed distance at their hit points inside the workspace (negative: inside the solid).
  if (const char* e = std::getenv("NGP_SWEEP_DEPTH_CHECK"); e && *e == '1') {
    std::vector<Eigen::Isometry3d> some;
    for (size_t n = 0; n < poses.size(); n += 8) some.push_back(poses[n]);
    std::printf("| T | hits | p10 mm | p50 mm | p90 mm | objects p50 mm | table p50 mm |\n");
    for (double t : {0.9, 0.7, 0.5, 0.3, 0.1}) {
      const recon::DepthMaps maps = recon::renderDepthMaps(density, camera, some, 0.25, t);
      std::vector<double> all, objects, table;
      int floaters[10] = {0};
      for (size_t v = 0; v < some.size(); ++v)
        for (int b = 0; b < maps.height; ++b)
          for (int a = 0; a < maps.width; ++a) {
            const float r = maps.range_m[v][size_t(b) * maps.width + a];
            if (!std::isfinite(r)) continue;
            const Eigen::Vector3d d =
                (some[v].linear() *
                 Eigen::Vector3d((a - maps.cx) / maps.fx, (b - maps.cy) / maps.fy, 1))
                    .normalized();
            const Eigen::Vector3d hit = some[v].translation() + r * d;
            if (!ws.contains(hit + Eigen::Vector3d(0, 0, 0.01))) continue;
            const double sd = gt.signedDistance(hit);
            all.push_back(sd);
            if (sd > 0.02) {
              ++floaters[std::clamp(int(hit.z() / 0.025), 0, 9)];
              continue;
            }
            (std::abs(gt.tableDistance(hit) - sd) < 1e-6 ? table : objects).push_back(sd);
          }
      auto q = [](std::vector<double> x, double f) {
        if (x.empty()) return std::nan("");
        std::nth_element(x.begin(), x.begin() + long(f * double(x.size() - 1)), x.end());
        return 1e3 * x[size_t(f * double(x.size() - 1))];
      };
      std::printf("| %.1f | %zu | %.2f | %.2f | %.2f | %.2f | %.2f |\n", t, all.size(), q(all, 0.1),
                  q(all, 0.5), q(all, 0.9), q(objects, 0.5), q(table, 0.5));
      std::printf("  hits 2 cm or more from any surface, by height (2.5 cm bins):");
      for (int f : floaters) std::printf(" %d", f);
      std::printf("\n  within 2 cm: objects p10/p90 %.2f %.2f mm, table p10/p90 %.2f %.2f mm\n",
                  q(objects, 0.1), q(objects, 0.9), q(table, 0.1), q(table, 0.9));
    }
  }
  std::printf(
      "| surface | collision_pct | misclassification_pct | mean_l1_cm | max_l1_cm | unobserved | "
      "extraction s | wrong: solid at border / solid below 1 cm / other solid / free |\n");
  std::printf("| --- | --- | --- | --- | --- | --- | --- | --- |\n");
  // NGP_SWEEP_UNOBSERVED=both also scores every row with unobserved space free.
  const char* unobserved = std::getenv("NGP_SWEEP_UNOBSERVED");
  const bool both = unobserved && std::string(unobserved) == "both";
  // Every row starts from the defaults with NGP_SWEEP_SET applied; NGP_SWEEP_VARY adds rows to
  // each density row (parameter names and ranges: recon::extractionParameters()).
  const auto table = recon::extractionParameters();
  recon::ExtractionOptions base;
  for (const auto& [name, values] : bench::parameterList(std::getenv("NGP_SWEEP_SET")))
    setParameter(table, base, name, values.at(0));
  const auto vary = bench::parameterList(std::getenv("NGP_SWEEP_VARY"));
  std::vector<recon::ExtractionOptions> rows;
  for (double t : transmittances) {
    recon::ExtractionOptions eo = base;
    eo.surface = recon::SurfaceSource::kDepth;
    eo.surface_transmittance = t;
    rows.push_back(eo);
  }
  for (double thr : thresholds) {
    recon::ExtractionOptions eo = base;
    eo.surface = recon::SurfaceSource::kDensity;
    eo.density_threshold = thr;
    rows.push_back(eo);
    for (const auto& [name, values] : vary)
      for (const std::string& value : values) {
        recon::ExtractionOptions f = eo;
        setParameter(table, f, name, value);
        rows.push_back(f);
      }
  }
  for (size_t n = 0, count = rows.size(); both && n < count; ++n) {
    rows.push_back(rows[n]);
    rows.back().unobserved_free = true;
  }
  for (const recon::ExtractionOptions& eo : rows) {
    const bool depth = eo.surface == recon::SurfaceSource::kDepth;
    char name[96];
    std::snprintf(name, sizeof(name), depth ? "depth_T%.2f" : "density_%.0f",
                  depth ? eo.surface_transmittance : eo.density_threshold);
    std::string label = std::string(name) + (eo.unobserved_free ? "_free" : "");
    // The parameters that differ from the base row, by name.
    for (const auto& p : table) {
      const std::string value = parameterText(p, eo);
      if (value != parameterText(p, base) && std::string(p.name) != "surface" &&
          std::string(p.name) != "unobserved" &&
          !(std::string(p.name) == (depth ? "surface_transmittance" : "density_threshold")))
        label += std::string("_") + p.name + "=" + value;
    }
    recon::ExtractionResult r;
    const double s = bench::seconds(
        [&] { r = recon::extractFromDensity(density, camera, poses, spec, ws, eo); });
    const sim::EsdfMetrics m = sim::computeEsdfMetrics(truth, r.esdf);
    // Where the wrong signs are: false solid near the workspace's xy border (3 cm), false solid
    // within 1 cm above the table, other false solid, and false free (percent of all points).
    double border = 0, low = 0, other = 0, false_free = 0;
    int64_t solid_by_z[10] = {0}, free_by_z[10] = {0}, free_by_depth[10] = {0};
    for (int i = 0; i < spec.dims.x(); ++i)
      for (int j = 0; j < spec.dims.y(); ++j)
        for (int k = 0; k < spec.dims.z(); ++k) {
          const Eigen::Vector3d p = spec.point(i, j, k);
          const float g = truth.at(i, j, k), q = r.esdf.sample(p);
          if (g < 0) ++solid_by_z[std::clamp(int(p.z() / 0.025), 0, 9)];
          if ((g < 0) == (q < 0)) continue;
          if (g < 0) {
            ++false_free;
            ++free_by_z[std::clamp(int(p.z() / 0.025), 0, 9)];
            ++free_by_depth[std::clamp(int(-g / 0.002), 0, 9)];
          } else if ((p.head<2>() - ws.min().head<2>()).minCoeff() < 0.03 ||
                     (ws.max().head<2>() - p.head<2>()).minCoeff() < 0.03) {
            ++border;
          } else if (p.z() < 0.01) {
            ++low;
          } else {
            ++other;
          }
        }
    const double all = 0.01 * double(spec.size());
    if (const char* w = std::getenv("NGP_SWEEP_WRITE")) {
      std::filesystem::create_directories(w);
      writeDenseGrid(std::filesystem::path(w) / (label + ".esdf"), r.esdf);
      writeDenseGrid(std::filesystem::path(w) / (label + "_field.esdf"), r.occupancy);
    }
    if (plots) {
      std::filesystem::create_directories(plots);
      for (double z : {0.01, 0.07})
        sim::plotSdfSlice(gt, r.esdf,
                          std::filesystem::path(plots) /
                              ("slice_" + label + "_" + std::to_string(int(z * 100)) + "cm.png"),
                          z);
    }
    std::printf(
        "| %s | %.3f | %.3f | %.3f | %.3f | %.2f %% | %.1f | %.2f / %.2f / %.2f / %.2f |\n",
        label.c_str(), m.collision_pct, m.misclassification_pct, m.mean_l1_cm, m.max_l1_cm,
        100.0 * double(r.unobserved_voxels) / double(std::max<int64_t>(1, r.density_voxels)), s,
        border / all, low / all, other / all, false_free / all);
    if (r.table.found)
      std::printf(
          "  table plane: z = %.2f mm %+.5f x %+.5f y, support %.1f %%, rms %.2f mm, %ld "
          "columns flattened\n",
          1e3 * r.table.a, r.table.b, r.table.c, 100 * r.table.support, 1e3 * r.table.rms_m,
          long(r.table_columns));
    if (const char* e = std::getenv("NGP_SWEEP_DEPTH_CHECK"); e && *e == '1') {
      std::printf("  collision by height (2.5 cm bins, %%):");
      for (int z = 0; z < 10; ++z)
        std::printf(" %.1f",
                    100.0 * double(free_by_z[z]) / double(std::max<int64_t>(1, solid_by_z[z])));
      std::printf("\n  predicted-free solid points by depth inside (2 mm bins):");
      for (int64_t n : free_by_depth) std::printf(" %ld", long(n));
      std::printf("\n");
    }
    if (const char* e = std::getenv("NGP_SWEEP_CONTROL")) {
      sim::ControlEvalOptions co;
      co.pairs = std::atoi(e);
      const model::RobotModel model = model::RobotModel::panda();
      const robot::EsdfMap map(r.esdf);
      const sim::ControlEvalResult c = sim::evaluateControl(gt, model, map, &map, co);
      int guided = 0, at_start = 0;
      for (const sim::RunResult& run : c.runs) {
        guided += run.guided;
        at_start += run.guide_failure.rfind("waypoint 1 ", 0) == 0;
      }
      std::printf(
          "  control: success %.1f %%, max penetration %.3f cm, goal error %.2f cm, guided %d of "
          "%zu, guide failing at the first waypoint %d\n",
          c.success_rate_pct, c.max_penetration_cm, c.goal_error_cm, guided, c.runs.size(),
          at_start);
      if (const char* v = std::getenv("NGP_SWEEP_CONTROL_RUNS"); v && *v == '1')
        for (const sim::RunResult& run : c.runs)
          if (!run.success)
            std::printf("    failed: goal error %.2f cm, penetration %.3f cm, guide: %s\n",
                        100 * run.goal_error_m, 100 * run.max_penetration_m,
                        run.guided ? "found" : run.guide_failure.c_str());
    }
    std::fflush(stdout);
  }
  return 0;
}
