#include <cstdio>

#include "commands.h"
#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"

namespace ngpmpc::cli {

Runner addGtEsdfCommand(CLI::App& app) {
  auto* cmd = app.add_subcommand("gt-esdf", "exact ground-truth ESDF of a scene");
  struct Args {
    std::string scene, out, dense;
    double voxel_m = 0, padding_m = 0;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("scene", a->scene, "scene file (ngpmpc-scene/1)")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("--out", a->out, "output .vdb (FloatGrid \"esdf\")")->required();
  cmd->add_option("--voxel", a->voxel_m,
                  "uniform voxel size in metres (default: the 300 x 250 x 90 metric grid)")
      ->check(CLI::Range(0.0005, 0.5));
  cmd->add_option("--padding", a->padding_m, "grow the workspace box by this on every side (m)")
      ->check(CLI::Range(0.0, 2.0));
  cmd->add_option("--dense", a->dense, "also write the dense float32 form (.esdf)");
  return [a] {
    const sim::Scene scene = sim::loadScene(a->scene);
    GridSpec spec;
    const Eigen::Vector3d pad = Eigen::Vector3d::Constant(a->padding_m);
    if (a->voxel_m > 0) {
      spec = GridSpec::covering(scene.workspace_min - pad, scene.workspace_max + pad, a->voxel_m);
    } else {
      if (a->padding_m > 0) throw std::runtime_error("--padding needs --voxel");
      spec = sim::metricGrid(scene);
    }
    if (const std::string err = spec.validate(); !err.empty())
      throw std::runtime_error("grid: " + err);
    const sim::GroundTruth truth(scene);
    Progress progress("gt-esdf", spec.size(), "points");
    const DenseGrid grid = truth.evaluate(spec, &progress);
    progress.finish();
    writeEsdfVdb(a->out, grid);
    if (!a->dense.empty()) writeDenseGrid(a->dense, grid);
    std::printf(
        "ground truth of %s: %d x %d x %d samples (voxel %.4g x %.4g x %.4g m) in %.1f s -> %s\n",
        scene.name.c_str(), spec.dims.x(), spec.dims.y(), spec.dims.z(), spec.voxel_size_m.x(),
        spec.voxel_size_m.y(), spec.voxel_size_m.z(), progress.elapsedSeconds(), a->out.c_str());
  };
}

}  // namespace ngpmpc::cli
