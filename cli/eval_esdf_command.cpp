#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include "commands.h"
#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"
#include "ngpmpc/sim/plots.h"

namespace ngpmpc::cli {

Runner addEvalEsdfCommand(CLI::App& app) {
  auto* cmd =
      app.add_subcommand("eval-esdf", "Table I accuracy metrics of an ESDF against ground truth");
  struct Args {
    std::string scene, esdf, json, plots;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("scene", a->scene, "scene file (ngpmpc-scene/1)")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("esdf", a->esdf, "predicted ESDF (.vdb or .esdf)")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("--json", a->json, "write the metrics here")->required();
  cmd->add_option("--plots", a->plots, "folder for accuracy_curve.png and sdf_slice.png");
  return [a] {
    const sim::Scene scene = sim::loadScene(a->scene);
    const DenseGrid prediction = readEsdf(a->esdf);
    const sim::GroundTruth truth(scene);
    const GridSpec spec = sim::metricGrid(scene);
    Progress progress("ground truth", spec.size(), "points");
    const DenseGrid gt = truth.evaluate(spec, &progress);
    progress.finish();
    sim::EsdfMetrics m = sim::computeEsdfMetrics(gt, prediction);
    m.seconds += progress.elapsedSeconds();
    const std::vector<sim::PartErrors> parts = sim::errorsByPart(truth, gt, prediction);
    nlohmann::json j = m.toJson();
    j["by_part"] = sim::toJson(parts);
    j["scene"] = scene.name;
    j["esdf"] = a->esdf;
    std::ofstream out(a->json);
    if (!out) throw std::runtime_error(a->json + ": cannot open for writing");
    out << j.dump(2) << "\n";
    if (!a->plots.empty()) {
      std::filesystem::create_directories(a->plots);
      sim::plotAccuracyCurve(m, std::filesystem::path(a->plots) / "accuracy_curve.png");
      sim::plotSdfSlice(truth, prediction, std::filesystem::path(a->plots) / "sdf_slice.png");
    }
    auto show = [](double x) { return std::isfinite(x) ? x : -1.0; };
    std::printf("%-24s %12s\n", "metric", scene.name.c_str());
    std::printf("%-24s %12.3f\n", "collision_pct", m.collision_pct);
    std::printf("%-24s %12.3f\n", "misclassification_pct", m.misclassification_pct);
    std::printf("%-24s %12.3f%s\n", "mean_l1_cm", show(m.mean_l1_cm),
                std::isfinite(m.mean_l1_cm) ? "" : " (inf: uncovered)");
    std::printf("%-24s %12.3f\n", "max_l1_cm", show(m.max_l1_cm));
    std::printf("%-24s %12lld\n", "points", (long long)m.points);
    std::printf("%-24s %12.1f\n", "seconds", m.seconds);
    if (!parts.empty()) {
      // Each error point charged to the solid whose surface is nearest: which object fails.
      std::printf("\nwhere the errors lie (points, by nearest surface; all in %s by_part):\n",
                  a->json.c_str());
      std::printf("  %-26s %10s %12s %12s %10s\n", "part", "collision", "false solid", "L1 > 1 cm",
                  "max L1 cm");
      for (size_t n = 0; n < std::min<size_t>(parts.size(), 8); ++n)
        std::printf("  %-26s %10lld %12lld %12lld %10.2f\n", parts[n].name.c_str(),
                    (long long)parts[n].collisions, (long long)parts[n].false_solid,
                    (long long)parts[n].large_l1, show(parts[n].max_l1_cm));
    }
  };
}

}  // namespace ngpmpc::cli
