// ngpmpc eval-suite: generated scenes end to end (make-scene, render, reconstruct, Table I,
// Table II), one folder per seed, resumable, summarised as DIR/suite.json and DIR/suite.md.
//
// Every step runs as a child `ngpmpc` process with the same command line a user would type,
// its output in the seed's folder. A step that succeeded leaves a marker holding its command
// line; a rerun skips it while the line is unchanged and redoes it, and every later step of
// that seed, when it differs (other options) or when the marker is missing (killed midway).

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "commands.h"
#include "ngpmpc/common/child_process.h"
#include "ngpmpc/sim/metrics.h"
#include "ngpmpc/sim/scene_generator.h"

namespace ngpmpc::cli {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

using sim::kPaperRow;
using PaperRow = sim::PaperRowEntry;
// Table II figures; for the first two, larger is better.
const char* const kControlMetrics[] = {"success_rate_pct", "paper_success_rate_pct",
                                       "max_penetration_cm", "goal_error_cm"};

std::string joined(const std::vector<std::string>& argv) {
  std::string s;
  for (size_t i = 1; i < argv.size(); ++i) s += (i > 1 ? " " : "") + argv[i];
  return s;
}

std::string readText(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void writeAtomically(const fs::path& p, const std::string& text) {
  const fs::path tmp = p.string() + ".tmp";
  {
    std::ofstream out(tmp);
    if (!out) throw std::runtime_error(tmp.string() + ": cannot open for writing");
    out << text;
    out.flush();
    if (!out) throw std::runtime_error(tmp.string() + ": write failed");
  }
  fs::rename(tmp, p);
}

std::string lastLines(const std::string& text, int n) {
  size_t pos = text.size();
  for (int i = 0; i <= n && pos > 0; ++i) pos = text.rfind('\n', pos - 1);
  return pos == std::string::npos ? text : text.substr(pos + 1);
}

// Runs the steps of one seed in order, skipping those already done with the same command.
class SeedRun {
 public:
  SeedRun(fs::path dir, std::string exe, std::string label)
      : dir_(std::move(dir)), exe_(std::move(exe)), label_(std::move(label)) {
    fs::create_directories(dir_);
  }

  void step(const std::string& name, std::vector<std::string> args) {
    args.insert(args.begin(), {exe_, "--quiet"});
    const fs::path marker = dir_ / ("." + name + ".done");
    const std::string line = joined(args);
    if (!redo_ && fs::exists(marker) && readText(marker) == line) {
      std::printf("[%s] %-12s done before, kept\n", label_.c_str(), name.c_str());
      return;
    }
    redo_ = true;  // everything after a rerun step depends on it
    fs::remove(marker);
    const auto start = std::chrono::steady_clock::now();
    std::printf("[%s] %-12s running: ngpmpc %s\n", label_.c_str(), name.c_str(),
                line.substr(line.find(' ') + 1).c_str());
    ChildProcess child(args, (dir_ / (name + ".log")).string(), 5.0);
    int status = -1;
    while ((status = child.wait(3600.0)) < 0) {
    }
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (status != 0)
      throw std::runtime_error(name + " failed (exit " + std::to_string(status) + "); " +
                               child.logPath() + " ends:\n" + lastLines(child.log(), 6));
    writeAtomically(marker, line);
    seconds_[name] = seconds;
    std::printf("[%s] %-12s %.0f s\n", label_.c_str(), name.c_str(), seconds);
  }
  const json& seconds() const { return seconds_; }

 private:
  fs::path dir_;
  std::string exe_, label_;
  bool redo_ = false;
  json seconds_ = json::object();
};

std::vector<std::string> withExtra(std::vector<std::string> args,
                                   const std::vector<std::string>& extra) {
  args.insert(args.end(), extra.begin(), extra.end());
  return args;
}

double number(const json& j, const char* key) {
  return j.contains(key) && j[key].is_number() ? j[key].get<double>() : NAN;
}

// How far a scene is from the paper's row: its largest metric / row ratio.
double distanceFromPaper(const json& scene) {
  double worst = 0;
  for (const PaperRow& r : kPaperRow) {
    const double v = number(scene, r.metric);
    worst = std::max(worst, std::isfinite(v) ? v / r.value : INFINITY);
  }
  return worst;
}

std::string markdown(const json& suite) {
  std::ostringstream md;
  md << "| scene | collision % | misclass. % | mean L1 cm | max L1 cm | Table II success % "
        "| paper protocol % | max penetration cm | reconstruct s |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n";
  auto cell = [](const json& j, const char* key, int digits) {
    const double v = number(j, key);
    if (!std::isfinite(v)) return std::string("-");
    if (std::abs(v) >= 1e6) return std::string("inf");  // uncovered points read as FLT_MAX
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.*f", digits, v);
    return std::string(buf);
  };
  auto row = [&](const std::string& name, const json& j) {
    md << "| " << name << " | " << cell(j, "collision_pct", 2) << " | "
       << cell(j, "misclassification_pct", 2) << " | " << cell(j, "mean_l1_cm", 3) << " | "
       << cell(j, "max_l1_cm", 2) << " | " << cell(j, "success_rate_pct", 1) << " | "
       << cell(j, "paper_success_rate_pct", 1) << " | " << cell(j, "max_penetration_cm", 2) << " | "
       << cell(j, "reconstruct_s", 0) << " |\n";
  };
  for (const json& s : suite["scenes"]) {
    if (s.contains("error"))
      md << "| " << s["name"].get<std::string>()
         << " | failed: " << s["error"].get<std::string>().substr(0, 80) << " |||||||||\n";
    else
      row(s["name"].get<std::string>(), s);
  }
  row("**mean**", suite["mean"]);
  row("**worst**", suite["worst"]);
  md << "| paper (8k steps)";
  for (const PaperRow& r : kPaperRow) md << " | " << r.value;
  md << " | | | | |\n";
  return md.str();
}

}  // namespace

Runner addEvalSuiteCommand(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "eval-suite",
      "generated scenes end to end: render, reconstruct, Table I and Table II per seed "
      "(resumable), summarised in DIR/suite.json and DIR/suite.md");
  struct Args {
    std::string seeds = "1001-1006", profile = "realistic", out, ycb_dir;
    int views = 120, pairs = 20;
    std::vector<std::string> render_args, reconstruct_args, esdf_args, control_args;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("--seeds", a->seeds, "seeds, as 1001-1006 or 1,4,7-9 (1-30: tuning set)")
      ->capture_default_str();
  cmd->add_option("--profile", a->profile, "render profile: clean | realistic | hard")
      ->check(CLI::IsMember({"clean", "realistic", "hard"}))
      ->capture_default_str();
  cmd->add_option("--out", a->out, "suite folder (one sub-folder per seed)")->required();
  cmd->add_option("--views", a->views, "views per scan")
      ->check(CLI::Range(8, 2000))
      ->capture_default_str();
  cmd->add_option("--pairs", a->pairs, "Table II start/goal pairs per scene")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  // Extra arguments per step, one flag per argument: --reconstruct-arg=--iterations
  // --reconstruct-arg=1000. They are part of the step's command line, so a change redoes it.
  cmd->add_option("--render-arg", a->render_args, "extra argument for every render (repeatable)");
  cmd->add_option("--reconstruct-arg", a->reconstruct_args,
                  "extra argument for every reconstruct (repeat the flag for each, e.g. "
                  "--reconstruct-arg=--iterations --reconstruct-arg=1000)");
  cmd->add_option("--eval-esdf-arg", a->esdf_args,
                  "extra argument for every eval-esdf (repeatable)");
  cmd->add_option("--eval-control-arg", a->control_args,
                  "extra argument for every eval-control (repeatable)");
  cmd->add_option("--ycb-dir", a->ycb_dir,
                  "folder of the YCB meshes (default: ../shared/data/ycb)");
  return [a] {
    const std::vector<uint32_t> seeds = sim::parseSeedList(a->seeds);
    const std::string exe = fs::read_symlink("/proc/self/exe").string();
    const fs::path root = a->out;
    fs::create_directories(root);
    const std::string ycb = a->ycb_dir.empty() ? defaultYcbDir().string() : a->ycb_dir;
    const auto start = std::chrono::steady_clock::now();

    json scenes = json::array();
    int failed = 0;
    for (size_t i = 0; i < seeds.size(); ++i) {
      const std::string id = "seed-" + std::to_string(seeds[i]);
      const fs::path dir = root / id;
      const std::string label =
          id + " " + std::to_string(i + 1) + "/" + std::to_string(seeds.size());
      SeedRun run(dir, exe, label);
      const std::string scene = (dir / "scene" / "scene.json").string();
      const std::string esdf = (dir / "recon" / "esdf.vdb").string();
      json s = {{"seed", seeds[i]}, {"name", "generated-" + std::to_string(seeds[i])}};
      try {
        run.step("make-scene", {"make-scene", "--seed", std::to_string(seeds[i]), "--out", scene,
                                "--ycb-dir", ycb});
        run.step("render", withExtra({"render", scene, "--out", (dir / "scan").string(),
                                      "--profile", a->profile, "--views", std::to_string(a->views),
                                      "--seed", std::to_string(seeds[i]), "--true-poses"},
                                     a->render_args));
        // The trained field is kept (recon/field): ablations re-score it without training.
        std::vector<std::string> rec = {"reconstruct",  (dir / "scan" / "transforms.json").string(),
                                        "--out",        (dir / "recon").string(),
                                        "--save-field", (dir / "recon" / "field").string()};
        run.step("reconstruct", withExtra(rec, a->reconstruct_args));
        run.step("eval-esdf",
                 withExtra({"eval-esdf", scene, esdf, "--json", (dir / "table1.json").string(),
                            "--plots", (dir / "plots").string()},
                           a->esdf_args));
        run.step(
            "eval-control",
            withExtra({"eval-control", scene, esdf, "--json", (dir / "table2.json").string(),
                       "--pairs", std::to_string(a->pairs), "--seed", std::to_string(seeds[i])},
                      a->control_args));
        const json t1 = readJsonFile(dir / "table1.json"), t2 = readJsonFile(dir / "table2.json");
        const json report = readJsonFile(dir / "recon" / "report.json");
        for (const PaperRow& r : kPaperRow) s[r.metric] = t1[r.metric];
        for (const char* m : kControlMetrics) s[m] = t2[m];
        s["pairs"] = t2["runs"].size();
        s["reconstruct_s"] = report["timings"]["total_s"];
        s["features"] = readJsonFile(scene)["generator"]["features"];
        s["step_seconds"] = run.seconds();
      } catch (const std::exception& e) {
        ++failed;
        s["error"] = e.what();
        std::fprintf(stderr, "[%s] failed: %s\n", label.c_str(), e.what());
      }
      scenes.push_back(s);
    }

    // Mean and worst over the scenes that finished; worst is per metric.
    json mean = json::object(), worst = json::object();
    std::vector<std::string> keys;
    for (const PaperRow& r : kPaperRow) keys.push_back(r.metric);
    keys.insert(keys.end(), std::begin(kControlMetrics), std::end(kControlMetrics));
    keys.push_back("reconstruct_s");
    for (const std::string& k : keys) {
      const bool higher_is_better = k == "success_rate_pct" || k == "paper_success_rate_pct";
      double sum = 0, w = higher_is_better ? INFINITY : -INFINITY;
      int n = 0;
      for (const json& s : scenes) {
        const double v = number(s, k.c_str());
        if (s.contains("error") || !std::isfinite(v)) continue;
        sum += v;
        ++n;
        w = higher_is_better ? std::min(w, v) : std::max(w, v);
      }
      mean[k] = n ? json(sum / n) : json(nullptr);
      worst[k] = n ? json(w) : json(nullptr);
    }
    // The scene furthest from the paper's row; its SDF slice goes beside the table.
    const json* far = nullptr;
    for (const json& s : scenes)
      if (!s.contains("error") && (!far || distanceFromPaper(s) > distanceFromPaper(*far)))
        far = &s;
    json paper = json::object();
    for (const PaperRow& r : kPaperRow) paper[r.metric] = r.value;
    json suite = {{"format", "ngpmpc-suite/1"},
                  {"seeds", a->seeds},
                  {"profile", a->profile},
                  {"views", a->views},
                  {"pairs", a->pairs},
                  {"render_args", a->render_args},
                  {"reconstruct_args", a->reconstruct_args},
                  {"eval_esdf_args", a->esdf_args},
                  {"eval_control_args", a->control_args},
                  {"scenes", scenes},
                  {"mean", mean},
                  {"worst", worst},
                  {"paper_row", paper},
                  {"failed", failed}};
    if (far) {
      const fs::path slice = root / ("seed-" + std::to_string((*far)["seed"].get<uint32_t>())) /
                             "plots" / "sdf_slice.png";
      suite["worst_scene"] = (*far)["name"];
      if (fs::exists(slice)) {
        fs::copy_file(slice, root / "worst_sdf_slice.png", fs::copy_options::overwrite_existing);
        suite["worst_scene_sdf_slice"] = "worst_sdf_slice.png";
      }
    }
    writeAtomically(root / "suite.json", suite.dump(2) + "\n");
    std::string md = "# eval-suite: seeds " + a->seeds + ", " + a->profile + " profile, " +
                     std::to_string(a->views) + " views\n\n" + markdown(suite);
    if (far)
      md += "\nFurthest from the paper's row: " + (*far)["name"].get<std::string>() +
            " (SDF slice: worst_sdf_slice.png)\n";
    writeAtomically(root / "suite.md", md);
    const double minutes =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() / 60;
    std::printf("%s", md.c_str());
    std::printf("wrote %s and %s (%.1f min)\n", (root / "suite.json").c_str(),
                (root / "suite.md").c_str(), minutes);
    if (failed > 0)
      throw std::runtime_error(std::to_string(failed) + " of " + std::to_string(seeds.size()) +
                               " scenes failed; see their logs under " + root.string());
  };
}

}  // namespace ngpmpc::cli
