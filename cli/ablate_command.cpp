// ngpmpc ablate: the extraction stages switched off one at a time, re-scored from the fields
// that `eval-suite` saved (no training), Table I per seed and variant, the mean over seeds and
// each variant's change against the defaults.

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "commands.h"
#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/common/parameters.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/common/transforms_json.h"
#include "ngpmpc/recon/extraction.h"
#include "ngpmpc/recon/reconstruct.h"
#include "ngpmpc/recon/saved_field.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"
#include "ngpmpc/sim/scene_generator.h"

namespace ngpmpc::cli {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// Each stage after the density threshold, and the setting that switches it off.
struct Variant {
  const char* name;
  const char* settings;  // "parameter=value;..." in recon::extractionParameters() names
};
constexpr Variant kVariants[] = {
    {"defaults", ""},
    {"no_floater_carving", "carve_floaters=false"},
    {"no_specks", "min_component_m3=0"},
    {"no_haze", "haze_peak_density=0"},
    {"no_table_plane", "table_layer_m=0"},
    {"no_roof_fill", "roof_fill_density=0"},
    {"no_surface_offset", "surface_offset_m=0"},
    {"no_visibility", "unobserved=free"},
    {"no_workspace_floor", "workspace_floor=false"},
};
const char* const kMetrics[] = {"collision_pct", "misclassification_pct", "mean_l1_cm",
                                "max_l1_cm"};

void applySettings(recon::ExtractionOptions* o, const std::string& settings) {
  std::stringstream ss(settings);
  std::string item;
  while (std::getline(ss, item, ';')) {
    const size_t eq = item.find('=');
    if (eq == std::string::npos) throw std::invalid_argument("bad setting \"" + item + "\"");
    setParameter(recon::extractionParameters(), *o, item.substr(0, eq), item.substr(eq + 1));
  }
}

// A density field from the ground truth on `spec`: sigma = threshold * exp(-4 d / voxel), d the
// signed distance, so that the extraction's log field log(threshold / sigma) is 4 d / voxel,
// linear through the surface (marching cubes puts it on the true one) and clamped two voxels
// away, as a trained field's.
DenseGrid truthDensity(const sim::GroundTruth& truth, const GridSpec& spec,
                       const recon::ExtractionOptions& o) {
  const double voxel = spec.voxel_size_m.minCoeff();
  DenseGrid sd = truth.evaluate(spec);
  for (float& v : sd.values())
    v = float(o.density_threshold * std::exp(std::clamp(-4.0 * double(v) / voxel, -30.0, 30.0)));
  return sd;
}

}  // namespace

Runner addAblateCommand(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "ablate",
      "each extraction stage switched off in turn, re-scored (Table I) from the fields an "
      "eval-suite folder saved; writes ablation.json and ablation.md");
  struct Args {
    std::string suite, seeds = "1-30", variants, base, density = "trained";
    std::vector<std::string> extra;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("--suite", a->suite, "an eval-suite folder")->required();
  cmd->add_option("--seeds", a->seeds, "seeds of that folder (1-30: the tuning set)")
      ->capture_default_str();
  cmd->add_option("--variants", a->variants,
                  "comma-separated subset of defaults, no_floater_carving, no_specks, no_haze, "
                  "no_table_plane, no_roof_fill, no_surface_offset, no_visibility, "
                  "no_workspace_floor (default: all)");
  cmd->add_option("--base", a->base,
                  "settings applied to every variant over each reconstruction's own, as "
                  "parameter=value;... (for example the current defaults on an older suite)");
  cmd->add_option("--variant", a->extra,
                  "one more variant, NAME=SETTINGS with SETTINGS as parameter=value;... (for "
                  "example floor=workspace_floor=true); repeatable");
  cmd->add_option("--density", a->density,
                  "trained (the saved field) | truth (a field made from the scene's ground truth "
                  "on the same grid, the threshold density on its surfaces: what the extraction "
                  "and the cameras' occlusion alone leave)")
      ->check(CLI::IsMember({"trained", "truth"}))
      ->capture_default_str();
  return [a] {
    // Variants of the command line: their names and settings live in `texts`.
    std::vector<std::string> texts = a->extra;
    std::vector<Variant> own;
    for (std::string& t : texts) {
      const size_t eq = t.find('=');
      if (eq == std::string::npos || eq == 0)
        throw std::runtime_error("--variant: expected NAME=SETTINGS, got \"" + t + "\"");
      t[eq] = '\0';
      own.push_back({t.c_str(), t.c_str() + eq + 1});
      recon::ExtractionOptions check;
      applySettings(&check, own.back().settings);  // a bad setting fails before any work
    }
    std::vector<const Variant*> variants;
    for (const Variant& v : kVariants)
      if (a->variants.empty() ||
          ("," + a->variants + ",").find("," + std::string(v.name) + ",") != std::string::npos)
        variants.push_back(&v);
    for (const Variant& v : own) variants.push_back(&v);
    for (const Variant* v : variants) {
      recon::ExtractionOptions check;
      applySettings(&check, v->settings);  // every variant's settings are valid before any work
    }
    if (variants.empty()) throw std::runtime_error("--variants: no known variant named");
    {
      recon::ExtractionOptions check;
      applySettings(&check, a->base);  // so is the base
    }
    const fs::path root = a->suite;
    json rows = json::array();
    for (uint32_t seed : sim::parseSeedList(a->seeds)) {
      const fs::path dir = root / ("seed-" + std::to_string(seed));
      const json report = readJsonFile(dir / "recon" / "report.json", "run eval-suite first");
      const sim::Scene scene = sim::loadScene(dir / "scene" / "scene.json");
      const ScanDataset scan = readTransformsJson(dir / "scan" / "transforms.json");
      DenseGrid density;
      std::vector<Eigen::Isometry3d> poses;
      recon::loadField(dir / "recon" / "field", &density, &poses);
      const GridSpec spec = sim::metricGrid(scene);
      const sim::GroundTruth truth(scene);
      const DenseGrid gt = truth.evaluate(spec);
      // The reconstruction's own ESDF grid (its dense file's header): each variant is extracted
      // onto it, as eval-esdf scored the reconstruction.
      const GridSpec esdf_spec = readEsdf(dir / "recon" / "esdf.esdf").spec();
      const Eigen::AlignedBox3d workspace(scene.workspace_min, scene.workspace_max);
      // The reconstruction's own settings, then each variant's change.
      recon::ExtractionOptions base;
      for (const auto& [key, value] : report["extraction"].items())
        setParameter(recon::extractionParameters(), base, key,
                     value.is_string() ? value.get<std::string>() : value.dump());
      applySettings(&base, a->base);
      if (a->density == "truth") density = truthDensity(truth, density.spec(), base);
      for (const Variant* v : variants) {
        recon::ExtractionOptions o = base;
        applySettings(&o, v->settings);
        std::printf("[seed-%u] %s\n", seed, v->name);
        const recon::ExtractionResult r =
            recon::extractFromDensity(density, scan.intrinsics, poses, esdf_spec, workspace, o);
        const sim::EsdfMetrics m = sim::computeEsdfMetrics(gt, r.esdf);
        json row = m.toJson();
        row.erase("accuracy_curve");
        // Where this variant's errors lie: the five parts with the most misclassified points.
        std::vector<sim::PartErrors> parts = sim::errorsByPart(truth, gt, r.esdf);
        parts.resize(std::min<size_t>(parts.size(), 5));
        row["by_part"] = sim::toJson(parts);
        row["extraction_stages"] = recon::stagesToJson(r.stages);
        row["seed"] = seed;
        row["variant"] = v->name;
        rows.push_back(row);
      }
    }
    // Means over seeds per variant, and their change against the defaults.
    json means = json::object();
    for (const Variant* v : variants) {
      json mean = json::object();
      for (const char* k : kMetrics) {
        double sum = 0;
        int n = 0;
        for (const json& r : rows)
          if (r["variant"] == v->name && r[k].is_number()) {
            sum += r[k].get<double>();
            ++n;
          }
        mean[k] = n ? json(sum / n) : json(nullptr);
      }
      means[v->name] = mean;
    }
    std::ostringstream md;
    md << "| variant | collision % | misclass. % | mean L1 cm | max L1 cm |\n| --- | --- | --- | "
          "--- | --- |\n";
    for (const Variant* v : variants) {
      md << "| " << v->name;
      for (const char* k : kMetrics) {
        const json& x = means[v->name][k];
        char buf[64];
        if (!x.is_number()) {
          std::snprintf(buf, sizeof buf, " | -");
        } else if (std::abs(x.get<double>()) >= 1e6) {
          std::snprintf(buf, sizeof buf, " | inf");  // uncovered points read as FLT_MAX
        } else if (means.contains("defaults") && means["defaults"][k].is_number() &&
                   std::abs(means["defaults"][k].get<double>()) < 1e6 &&
                   v->name != std::string("defaults")) {
          std::snprintf(buf, sizeof buf, " | %.3f (%+.3f)", x.get<double>(),
                        x.get<double>() - means["defaults"][k].get<double>());
        } else {
          std::snprintf(buf, sizeof buf, " | %.3f", x.get<double>());
        }
        md << buf;
      }
      md << " |\n";
    }
    const json out = {{"format", "ngpmpc-ablation/1"},
                      {"suite", a->suite},
                      {"seeds", a->seeds},
                      {"base", a->base},
                      {"density", a->density},
                      {"rows", rows},
                      {"means", means}};
    std::ofstream(root / "ablation.json") << out.dump(2) << "\n";
    std::ofstream(root / "ablation.md") << "# Ablation over seeds " << a->seeds << "\n\n"
                                        << md.str();
    std::printf("%s", md.str().c_str());
    std::printf("wrote %s and %s\n", (root / "ablation.json").c_str(),
                (root / "ablation.md").c_str());
  };
}

}  // namespace ngpmpc::cli
