// `ngpmpc demo`: the main job on a bundled scene, with no hardware. For now it runs the
// world half of the system: render a realistic wrist scan, compute the exact ground-truth ESDF,
// score a coarse 2 cm ESDF against it (the kind of map a voxel method would hand a controller),
// and write the pictures.

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "commands.h"
#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/common/transforms_json.h"
#include "ngpmpc/sim/control_eval.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"
#include "ngpmpc/sim/plots.h"
#include "ngpmpc/sim/scan_render.h"

namespace ngpmpc::cli {
namespace {

// A contact sheet of the first views, so a person sees what the camera saw.
void writeContactSheet(const std::filesystem::path& scan, const std::filesystem::path& png) {
  const ScanDataset d = readTransformsJson(scan / "transforms.json");
  std::vector<cv::Mat> rows, row;
  for (size_t n = 0; n < std::min<size_t>(12, d.frames.size()); ++n) {
    cv::Mat img = cv::imread((scan / d.frames[n].file_path).string());
    if (img.empty()) throw std::runtime_error(d.frames[n].file_path + ": cannot read");
    cv::resize(img, img, cv::Size(320, 240));
    row.push_back(img);
    if (row.size() == 4) {
      cv::Mat r;
      cv::hconcat(row, r);
      rows.push_back(r);
      row.clear();
    }
  }
  if (rows.empty()) return;
  cv::Mat sheet;
  cv::vconcat(rows, sheet);
  if (!cv::imwrite(png.string(), sheet)) throw std::runtime_error(png.string() + ": cannot write");
}

}  // namespace

Runner addDemoCommand(CLI::App& app) {
  auto* cmd = app.add_subcommand("demo", "the system end to end on a bundled scene (no hardware)");
  struct Args {
    std::string scene = std::string(NGPMPC_SOURCE_DIR) + "/sim/scenes/tabletop-1.json";
    std::string out = "out/demo";
    int views = 120;
    int reaches = 3;
    double coarse_voxel_m = 0.02;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("--scene", a->scene, "scene file")->check(CLI::ExistingFile);
  cmd->add_option("--out", a->out, "output folder");
  cmd->add_option("--views", a->views, "views in the scan")->check(CLI::Range(1, 10000));
  cmd->add_option("--reaches", a->reaches, "arm reaches on the coarse map (Table II), 0 for none")
      ->check(CLI::Range(0, 100));
  cmd->add_option("--coarse-voxel", a->coarse_voxel_m, "voxel of the coarse map that is scored (m)")
      ->check(CLI::Range(0.002, 0.1));
  return [a] {
    const std::filesystem::path out = a->out;
    std::filesystem::create_directories(out / "pictures");
    const sim::Scene scene = sim::loadScene(a->scene);
    std::printf("== demo on %s (%zu objects), output in %s\n", scene.name.c_str(),
                scene.objects.size(), out.c_str());

    std::printf("== 1/5 render a realistic wrist scan\n");
    sim::ScanRenderOptions ro;
    ro.profile = sim::ScanProfile::kRealistic;
    ro.views = a->views;
    ro.write_depth = true;
    ro.write_true_poses = true;
    sim::ScanRenderSummary rs;
    {
      Progress p("render", a->views, "views");
      rs = sim::renderScan(scene, ro, out / "scan", &p);
    }
    writeContactSheet(out / "scan", out / "pictures" / "scan_views.png");

    std::printf("== 2/5 exact ground-truth ESDF on the 300 x 250 x 90 metric grid\n");
    const sim::GroundTruth truth(scene);
    const GridSpec spec = sim::metricGrid(scene);
    DenseGrid gt;
    double gt_s;
    {
      Progress p("ground truth", spec.size(), "points");
      gt = truth.evaluate(spec, &p);
      p.finish();
      gt_s = p.elapsedSeconds();
    }
    writeEsdfVdb(out / "gt_esdf.vdb", gt);

    std::printf("== 3/5 a coarse %.0f mm ESDF of the same scene\n", 1000 * a->coarse_voxel_m);
    const Eigen::Vector3d pad = Eigen::Vector3d::Constant(a->coarse_voxel_m);
    const GridSpec coarse_spec =
        GridSpec::covering(scene.workspace_min - pad, scene.workspace_max + pad, a->coarse_voxel_m);
    const DenseGrid coarse = truth.evaluate(coarse_spec);
    writeEsdfVdb(out / "coarse_esdf.vdb", coarse);

    std::printf("== 4/5 score it (Table I metrics) and draw the pictures\n");
    const sim::EsdfMetrics m = sim::computeEsdfMetrics(gt, coarse);
    {
      nlohmann::json j = m.toJson();
      j["scene"] = scene.name;
      j["esdf"] = "coarse_esdf.vdb";
      std::ofstream(out / "coarse_metrics.json") << j.dump(2) << "\n";
    }
    sim::plotAccuracyCurve(m, out / "pictures" / "accuracy_curve.png");
    sim::plotSdfSlice(truth, coarse, out / "pictures" / "sdf_slice.png");

    sim::ControlEvalResult control;
    if (a->reaches > 0) {
      std::printf("== 5/5 reach %d goals with MPPI on the coarse map (simulated Panda)\n",
                  a->reaches);
      const robot::RobotModel panda = robot::RobotModel::panda();
      const robot::EsdfMap map(coarse);
      sim::ControlEvalOptions co;
      co.pairs = a->reaches;
      Progress p("reaches", a->reaches, "runs");
      control = sim::evaluateControl(truth, panda, map, &map, co, &p);
      p.finish();
      std::ofstream(out / "control_metrics.json") << control.toJson().dump(2) << "\n";
      sim::plotPaths(truth, control, out / "pictures" / "paths.png");
    }

    std::printf("\n%-34s %s\n", "summary", scene.name.c_str());
    std::printf("%-34s %d views, %.1f s (%.2f views/s), pose error %.2f mm / %.3f deg\n", "scan",
                rs.frames, rs.seconds, rs.frames / rs.seconds, 1000 * rs.mean_translation_error_m,
                rs.mean_rotation_error_deg);
    std::printf("%-34s %lld points in %.1f s\n", "ground truth", (long long)spec.size(), gt_s);
    std::printf(
        "%-34s collision_pct %.3f, misclassification_pct %.3f, mean_l1_cm %.3f, max_l1_cm %.3f\n",
        ("coarse ESDF (" + std::to_string(int(std::lround(1000 * a->coarse_voxel_m))) + " mm)")
            .c_str(),
        m.collision_pct, m.misclassification_pct, m.mean_l1_cm, m.max_l1_cm);
    if (a->reaches > 0)
      std::printf(
          "%-34s success_rate_pct %.1f, max_penetration_cm %.3f, goal_error_cm %.3f (%zu pairs)\n",
          "reaches on the coarse ESDF", control.success_rate_pct, control.max_penetration_cm,
          control.goal_error_cm, control.runs.size());
    std::printf("%-34s %s\n", "pictures", (out / "pictures").c_str());
  };
}

}  // namespace ngpmpc::cli
