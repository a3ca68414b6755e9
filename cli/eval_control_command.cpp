#include <cstdio>
#include <filesystem>
#include <fstream>

#include "commands.h"
#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/sim/control_eval.h"

namespace ngpmpc::cli {

Runner addEvalControlCommand(CLI::App& app) {
  auto* cmd = app.add_subcommand("eval-control",
                                 "Table II control metrics of an ESDF (MPPI on a simulated arm)");
  struct Args {
    std::string scene, esdf, json, plots, urdf, robot_config;
    int pairs = 20, particles = 500, steps = 500;
    uint64_t seed = 1;
    double height_m = 0.10;
    bool no_guidance = false;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("scene", a->scene, "scene file (ngpmpc-scene/1)")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("esdf", a->esdf, "the controller's ESDF (.vdb or .esdf)")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("--json", a->json, "write the metrics and per-run details here")->required();
  cmd->add_option("--pairs", a->pairs, "admissible start/goal pairs")->check(CLI::Range(1, 1000));
  cmd->add_option("--seed", a->seed, "seed of the pose sampler and the controller");
  cmd->add_option("--plots", a->plots, "folder for paths.png");
  cmd->add_option("--particles", a->particles, "MPPI particles")->check(CLI::Range(8, 20000));
  cmd->add_option("--steps", a->steps, "control steps per run (50 Hz)")
      ->check(CLI::Range(1, 100000));
  cmd->add_option("--height", a->height_m, "TCP height above the table (m)")
      ->check(CLI::Range(0.0, 0.5));
  cmd->add_option("--urdf", a->urdf, "robot URDF (default: the bundled Panda)")
      ->check(CLI::ExistingFile);
  cmd->add_option("--robot-config", a->robot_config, "robot YAML (tip link, limits, spheres)")
      ->check(CLI::ExistingFile);
  cmd->add_flag("--no-guidance", a->no_guidance,
                "plain MPPI towards the goal, without lift-travel-descend legs");
  return [a] {
    if (a->urdf.empty() != a->robot_config.empty())
      throw std::runtime_error("--urdf and --robot-config go together");
    const model::RobotModel model = a->urdf.empty()
                                        ? model::RobotModel::panda()
                                        : model::RobotModel::load(a->urdf, a->robot_config);
    const sim::Scene scene = sim::loadScene(a->scene);
    const sim::GroundTruth truth(scene);
    const robot::EsdfMap map(readEsdf(a->esdf));
    // The ground-truth ESDF on the same grid, for the paper's filtered success rate.
    const DenseGrid gt = truth.evaluate(map.grid().spec());
    float diff = 0;
    for (size_t i = 0; i < gt.values().size(); ++i)
      diff = std::max(diff, std::abs(gt.values()[i] - map.grid().values()[i]));
    const robot::EsdfMap reference(gt);
    const bool same = diff < 1e-6f;
    sim::ControlEvalOptions o;
    o.pairs = a->pairs;
    o.seed = a->seed;
    o.steps = a->steps;
    o.height_m = a->height_m;
    o.mppi.particles = a->particles;
    o.mppi.seed = a->seed;
    o.guidance = !a->no_guidance;
    Progress progress("eval-control", a->pairs * (same ? 1 : 2), "runs");
    const sim::ControlEvalResult r =
        sim::evaluateControl(truth, model, map, same ? &map : &reference, o, &progress);
    progress.finish();
    nlohmann::json j = r.toJson();
    j["scene"] = scene.name;
    j["esdf"] = a->esdf;
    j["esdf_is_ground_truth"] = same;
    std::ofstream out(a->json);
    if (!out) throw std::runtime_error(a->json + ": cannot open for writing");
    out << j.dump(2) << "\n";
    if (!a->plots.empty()) {
      std::filesystem::create_directories(a->plots);
      sim::plotPaths(truth, r, std::filesystem::path(a->plots) / "paths.png");
    }
    std::printf("%-24s %12s\n", "metric", scene.name.c_str());
    std::printf("%-24s %12.3f\n", "max_penetration_cm", r.max_penetration_cm);
    std::printf("%-24s %12.3f\n", "goal_error_cm", r.goal_error_cm);
    std::printf("%-24s %12.1f\n", "success_rate_pct", r.success_rate_pct);
    std::printf("%-24s %12.1f\n", "paper_success_rate_pct", r.paper_success_rate_pct);
    std::printf("%-24s %12d\n", "pairs", int(r.runs.size()));
    std::printf("%-24s %12.1f\n", "seconds", r.seconds);
  };
}

}  // namespace ngpmpc::cli
