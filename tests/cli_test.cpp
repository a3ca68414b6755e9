// The ngpmpc command line as a user runs it: render, gt-esdf and eval-esdf on a bundled scene,
// and one-line errors with a non-zero exit on bad input.

#include <gtest/gtest.h>

#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cstdio>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "cli_run.h"
#include "ngpmpc/common/esdf_vdb.h"

namespace {

using Result = ngpmpc::test::CliResult;
using ngpmpc::test::readJson;

Result run(const std::string& args) { return ngpmpc::test::runCli(NGPMPC_CLI, args); }

const std::string kScenes = std::string(NGPMPC_SOURCE_DIR) + "/sim/scenes/";
const std::filesystem::path kOut = std::filesystem::temp_directory_path() / "ngpmpc_cli_test";

TEST(Cli, RenderWritesAnInstantNgpDataset) {
  std::filesystem::remove_all(kOut / "render");
  const Result r =
      run("render " + kScenes + "tabletop-1.json --out " + (kOut / "render").string() +
          " --views 3 --width 64 --height 48 --depth --profile realistic --true-poses");
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("rendered 3 views"), std::string::npos) << r.output;
  const nlohmann::json t = readJson(kOut / "render" / "transforms.json");
  ASSERT_EQ(t["frames"].size(), 3u);
  EXPECT_EQ(t["w"], 64);
  EXPECT_EQ(t["ngpmpc"]["units"], "metres");
  for (const auto& f : t["frames"]) {
    EXPECT_TRUE(std::filesystem::exists(kOut / "render" / f["file_path"].get<std::string>()));
    EXPECT_TRUE(std::filesystem::exists(kOut / "render" / f["depth_file_path"].get<std::string>()));
  }
  EXPECT_TRUE(std::filesystem::exists(kOut / "render" / "transforms_true.json"));
}

TEST(Cli, GroundTruthScoresZeroAgainstItselfAndPlots) {
  std::filesystem::create_directories(kOut);
  const auto vdb = kOut / "gt2.vdb";
  Result r = run("gt-esdf " + kScenes + "tabletop-2.json --out " + vdb.string() + " --dense " +
                 (kOut / "gt2.esdf").string());
  ASSERT_EQ(r.status, 0) << r.output;
  const ngpmpc::DenseGrid g = ngpmpc::readEsdf(vdb);
  EXPECT_EQ(g.spec().dims, Eigen::Vector3i(300, 250, 90));
  EXPECT_EQ(ngpmpc::readEsdf(kOut / "gt2.esdf").values(), g.values());
  std::filesystem::remove_all(kOut / "plots");
  r = run("eval-esdf " + kScenes + "tabletop-2.json " + vdb.string() + " --json " +
          (kOut / "e2.json").string() + " --plots " + (kOut / "plots").string());
  ASSERT_EQ(r.status, 0) << r.output;
  const nlohmann::json m = readJson(kOut / "e2.json");
  EXPECT_EQ(m["collision_pct"], 0.0);
  EXPECT_EQ(m["misclassification_pct"], 0.0);
  EXPECT_EQ(m["mean_l1_cm"], 0.0);
  EXPECT_EQ(m["max_l1_cm"], 0.0);
  EXPECT_EQ(m["points"], 6750000);
  EXPECT_EQ(m["accuracy_curve"].size(), 50u);
  EXPECT_TRUE(std::filesystem::exists(kOut / "plots" / "accuracy_curve.png"));
  EXPECT_TRUE(std::filesystem::exists(kOut / "plots" / "sdf_slice.png"));
}

TEST(Cli, UniformVoxelGridWithPadding) {
  const auto vdb = kOut / "gt3_1cm.vdb";
  const Result r = run("gt-esdf " + kScenes + "tabletop-3.json --out " + vdb.string() +
                       " --voxel 0.01 --padding 0.05");
  ASSERT_EQ(r.status, 0) << r.output;
  const ngpmpc::DenseGrid g = ngpmpc::readEsdf(vdb);
  EXPECT_EQ(g.spec().dims, Eigen::Vector3i(85, 70, 33));
  EXPECT_NEAR(g.spec().voxel_size_m.x(), 0.01, 1e-12);
}

TEST(Cli, BadInputFailsWithOneLineReason) {
  std::filesystem::create_directories(kOut);
  Result r = run("gt-esdf /nonexistent/scene.json --out x.vdb");
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.output.find("/nonexistent/scene.json"), std::string::npos) << r.output;

  std::ofstream(kOut / "wrong_format.json") << R"({"format": "other/1"})";
  r = run("gt-esdf " + (kOut / "wrong_format.json").string() + " --out " +
          (kOut / "x.vdb").string());
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("error: "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("format: must be \"ngpmpc-scene/1\""), std::string::npos) << r.output;
  EXPECT_FALSE(std::filesystem::exists(kOut / "x.vdb"));

  std::ofstream(kOut / "junk.vdb") << "junk";
  r = run("eval-esdf " + kScenes + "tabletop-1.json " + (kOut / "junk.vdb").string() + " --json " +
          (kOut / "junk.json").string());
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("junk.vdb"), std::string::npos) << r.output;

  r = run("render " + kScenes + "tabletop-1.json --out " + (kOut / "r").string() + " --views 0");
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.output.find("--views"), std::string::npos) << r.output;

  r = run("render " + kScenes + "tabletop-1.json --out " + (kOut / "r").string() +
          " --distortion 0.1,abc,0,0");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("--distortion: \"abc\" is not a number"), std::string::npos) << r.output;
}

std::string readText(const std::filesystem::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

TEST(Cli, MakeSceneIsDeterministicPerSeed) {
  std::filesystem::remove_all(kOut / "gen");
  const auto a = kOut / "gen" / "a" / "scene.json", b = kOut / "gen" / "b" / "scene.json";
  Result r = run("make-scene --seed 12 --out " + a.string());
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("covers"), std::string::npos) << r.output;
  ASSERT_EQ(run("make-scene --seed 12 --out " + b.string()).status, 0);
  EXPECT_EQ(readText(a), readText(b));
  EXPECT_EQ(readJson(a)["generator"]["seed"], 12);
  r = run("make-scene --seed 12 --out " + a.string() + " --ycb-dir /nonexistent");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("YCB mesh not found"), std::string::npos) << r.output;
}

// A tiny suite (few views, few steps): every table field present, a rerun keeps what is done,
// a step whose marker is gone (killed midway) runs again, and other reconstruct options redo
// the reconstruction and what follows it.
TEST(Cli, EvalSuiteRunsResumesAndRedoesChangedSteps) {
  const auto dir = kOut / "suite";
  std::filesystem::remove_all(dir);
  // Small images, short training, 6 mm density and 1 cm ESDF grids and short control runs keep each
  // step short (also under the sanitizers); the extra arguments reach their steps.
  const std::string base = "eval-suite --seeds 3 --views 10 --pairs 1 --out " + dir.string() +
                           " --render-arg=--width --render-arg=160 --render-arg=--height"
                           " --render-arg=120 --render-arg=--spp --render-arg=1"
                           " --eval-control-arg=--particles --eval-control-arg=64"
                           " --eval-control-arg=--steps --eval-control-arg=150"
                           " --reconstruct-arg=--mesh-voxel --reconstruct-arg=0.006"
                           " --reconstruct-arg=--esdf-voxel --reconstruct-arg=0.01"
                           " --reconstruct-arg=--samples-per-batch --reconstruct-arg=8192" +
                           " --reconstruct-arg=--iterations ";
  Result r = run(base + "--reconstruct-arg=40");
  ASSERT_EQ(r.status, 0) << r.output;
  const nlohmann::json suite = readJson(dir / "suite.json");
  ASSERT_EQ(suite["scenes"].size(), 1u);
  for (const char* k : {"collision_pct", "misclassification_pct", "mean_l1_cm", "max_l1_cm",
                        "success_rate_pct", "max_penetration_cm", "reconstruct_s"}) {
    EXPECT_TRUE(suite["scenes"][0].contains(k)) << k;
    EXPECT_TRUE(suite["mean"].contains(k)) << k;
    EXPECT_TRUE(suite["worst"].contains(k)) << k;
  }
  EXPECT_NE(readText(dir / "suite.md").find("| generated-3 |"), std::string::npos);
  EXPECT_NE(readText(dir / "seed-3" / ".render.done").find("--width 160"), std::string::npos);
  EXPECT_NE(readText(dir / "seed-3" / ".eval-control.done").find("--steps 150"), std::string::npos);
  EXPECT_TRUE(std::filesystem::exists(dir / "worst_sdf_slice.png"));
  // The trained field is kept for ablations.
  EXPECT_TRUE(std::filesystem::exists(dir / "seed-3" / "recon" / "field" / "density.esdf"));
  EXPECT_TRUE(std::filesystem::exists(dir / "seed-3" / "recon" / "field" / "poses.json"));

  r = run(base + "--reconstruct-arg=40");
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("reconstruct  done before, kept"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("running"), std::string::npos) << r.output;

  std::filesystem::remove(dir / "seed-3" / ".eval-control.done");
  r = run(base + "--reconstruct-arg=40");
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("eval-esdf    done before, kept"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("eval-control running"), std::string::npos) << r.output;

  r = run(base + "--reconstruct-arg=41");
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("render       done before, kept"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("reconstruct  running"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("eval-esdf    running"), std::string::npos) << r.output;

  // The ablation re-scores the saved field: its defaults row is the suite's own Table I.
  r = run("ablate --suite " + dir.string() + " --seeds 3 --variants defaults,no_visibility");
  ASSERT_EQ(r.status, 0) << r.output;
  const nlohmann::json ablation = readJson(dir / "ablation.json");
  const nlohmann::json t1 = readJson(dir / "seed-3" / "table1.json");
  ASSERT_EQ(ablation["rows"].size(), 2u);
  EXPECT_EQ(ablation["rows"][0]["variant"], "defaults");
  EXPECT_NEAR(ablation["rows"][0]["collision_pct"].get<double>(), t1["collision_pct"].get<double>(),
              1e-9);
  EXPECT_NEAR(ablation["rows"][0]["misclassification_pct"].get<double>(),
              t1["misclassification_pct"].get<double>(), 1e-9);
  EXPECT_TRUE(ablation["means"].contains("no_visibility"));
  // Both say where the errors lie, by part; a 40-step field has errors somewhere.
  ASSERT_TRUE(t1["by_part"].is_array());
  EXPECT_FALSE(t1["by_part"].empty());
  EXPECT_TRUE(ablation["rows"][0]["by_part"].is_array());
  // And what each extraction stage changed, as report.json has it.
  ASSERT_TRUE(ablation["rows"][0]["extraction_stages"].is_array());
  ASSERT_FALSE(ablation["rows"][0]["extraction_stages"].empty());
  EXPECT_EQ(ablation["rows"][0]["extraction_stages"][0]["name"], "floaters");
  EXPECT_TRUE(ablation["rows"][0]["extraction_stages"][0].contains("voxels_made_solid"));
  // The same stages, with the same counts, as the reconstruction's own report (its field).
  const nlohmann::json stages =
      readJson(dir / "seed-3" / "recon" / "report.json")["extraction_stages"];
  ASSERT_EQ(stages.size(), ablation["rows"][0]["extraction_stages"].size());
  for (size_t i = 0; i < stages.size(); ++i)
    for (const char* k : {"name", "voxels_freed", "voxels_made_solid"})
      EXPECT_EQ(stages[i][k], ablation["rows"][0]["extraction_stages"][i][k]) << i << " " << k;

  // --base applies its settings under every variant: the defaults over a base that leaves
  // unobserved space free score as the no_visibility variant did above.
  r = run("ablate --suite " + dir.string() +
          " --seeds 3 --variants defaults --base unobserved=free");
  ASSERT_EQ(r.status, 0) << r.output;
  const nlohmann::json based = readJson(dir / "ablation.json");
  EXPECT_EQ(based["base"], "unobserved=free");
  ASSERT_EQ(based["rows"].size(), 1u);
  // (The same options give the same field: equal values, or both null where not finite.)
  for (const char* k : {"collision_pct", "misclassification_pct", "mean_l1_cm", "max_l1_cm"})
    EXPECT_EQ(based["rows"][0][k].dump(), ablation["rows"][1][k].dump()) << k;
  // A field made from the ground truth instead of the 40-step one (which holds almost nothing
  // yet): the chain's own floor, far under the trained field's error.
  r = run("ablate --suite " + dir.string() + " --seeds 3 --variants defaults --density truth");
  ASSERT_EQ(r.status, 0) << r.output;
  const nlohmann::json truth = readJson(dir / "ablation.json");
  EXPECT_EQ(truth["density"], "truth");
  EXPECT_LT(truth["rows"][0]["collision_pct"].get<double>(),
            0.5 * ablation["rows"][0]["collision_pct"].get<double>());
  EXPECT_LT(truth["rows"][0]["misclassification_pct"].get<double>(),
            ablation["rows"][0]["misclassification_pct"].get<double>());
  r = run("ablate --suite " + dir.string() + " --seeds 3 --density perfect");
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.output.find("--density"), std::string::npos) << r.output;
  r = run("ablate --suite " + dir.string() + " --seeds 3 --variants defaults --base bogus=1");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("bogus"), std::string::npos) << r.output;

  r = run("eval-suite --seeds 3-1 --out " + dir.string());
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("\"3-1\" ends before it starts"), std::string::npos) << r.output;

  // An ablation of a seed the suite never ran names the missing file and what makes it; a
  // damaged report names the file.
  r = run("ablate --suite " + dir.string() + " --seeds 4 --variants defaults");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("seed-4/recon/report.json: missing (run eval-suite first)"),
            std::string::npos)
      << r.output;
  std::ofstream(dir / "seed-3" / "recon" / "report.json") << "{\"extraction\": ";
  r = run("ablate --suite " + dir.string() + " --seeds 3 --variants defaults");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("report.json: not valid JSON"), std::string::npos) << r.output;
}

TEST(Cli, EveryCommandHasHelp) {
  for (const char* cmd : {"", "render", "gt-esdf", "eval-esdf", "make-scene", "eval-suite"}) {
    const Result r = run(std::string(cmd) + " --help");
    EXPECT_EQ(r.status, 0) << cmd;
    EXPECT_NE(r.output.find("Usage"), std::string::npos) << cmd << r.output;
  }
}

}  // namespace

namespace {

TEST(Cli, EvalControlWritesTheTableTwoMetrics) {
  std::filesystem::create_directories(kOut);
  const auto vdb = kOut / "gt1_1cm.vdb";
  Result r = run("gt-esdf " + kScenes + "tabletop-1.json --out " + vdb.string() +
                 " --voxel 0.01 --padding 0.05");
  ASSERT_EQ(r.status, 0) << r.output;
  r = run("eval-control " + kScenes + "tabletop-1.json " + vdb.string() + " --json " +
          (kOut / "c1.json").string() + " --pairs 1 --particles 128 --steps 300 --plots " +
          (kOut / "cplots").string());
  ASSERT_EQ(r.status, 0) << r.output;
  const nlohmann::json m = readJson(kOut / "c1.json");
  for (const char* key : {"max_penetration_cm", "goal_error_cm", "success_rate_pct",
                          "paper_success_rate_pct", "pairs"})
    EXPECT_TRUE(m.contains(key)) << key;
  EXPECT_EQ(m["pairs"], 1);
  EXPECT_EQ(m["runs"].size(), 1u);
  EXPECT_TRUE(std::filesystem::exists(kOut / "cplots" / "paths.png"));
  // A robot config without its URDF is refused.
  r = run("eval-control " + kScenes + "tabletop-1.json " + vdb.string() +
          " --json x.json --robot-config " + kScenes + "tabletop-1.json");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("--urdf and --robot-config go together"), std::string::npos) << r.output;
}

TEST(Cli, FitSpheresCoversTheBundledCapsules) {
  const Result r = run("fit-spheres " + std::string(NGPMPC_SOURCE_DIR) +
                       "/model/robots/panda/capsules.yaml --gap 0.008");
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("spheres:"), std::string::npos);
  EXPECT_NE(r.output.find("panda_hand:"), std::string::npos);
}

// Six 64 x 48 views of tabletop-2 in a fresh folder: enough for the reconstruct plumbing.
Result renderTinyScan(const std::filesystem::path& scan) {
  std::filesystem::remove_all(scan);
  return run("render " + kScenes + "tabletop-2.json --out " + scan.string() +
             " --views 6 --width 64 --height 48 --spp 1");
}

TEST(Cli, ReconstructWritesMeshEsdfAndReport) {
  const auto scan = kOut / "recon_scan";
  Result r = renderTinyScan(scan);
  ASSERT_EQ(r.status, 0) << r.output;
  const auto out = kOut / "recon";
  r = run("reconstruct " + (scan / "transforms.json").string() + " --out " + out.string() +
          " --iterations 20 --samples-per-batch 8192 --workspace 0.4,-0.1,0.0,0.6,0.1,0.1"
          " --mesh-voxel 0.005 --esdf-voxel 0.01 --holdout-every 3");
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("reconstructed 4 frames"), std::string::npos) << r.output;
  const nlohmann::json rep = readJson(out / "report.json");
  EXPECT_EQ(rep["settings"]["iterations"], 20);
  EXPECT_EQ(rep["frames"]["held_out"], 2);
  EXPECT_EQ(rep["extraction"]["unobserved"], "occupied");
  for (const char* key : {"final_loss", "held_out_psnr_db", "mesh", "timings", "pose_refinement"})
    EXPECT_TRUE(rep.contains(key)) << key;
  EXPECT_GT(double(rep["extraction"]["table_layer_m"]), 0.0);
  EXPECT_GT(double(rep["extraction"]["roof_fill_density"]), 0.0);
  EXPECT_TRUE(rep.contains("roof_fill_share"));
  // The default (ExtractionOptions::surface_offset_m) is reported.
  EXPECT_DOUBLE_EQ(double(rep["extraction"]["surface_offset_m"]), 0.0);
  for (const char* key : {"found", "z_m", "support", "rms_m", "columns_flattened"})
    EXPECT_TRUE(rep["table_plane"].contains(key)) << key;
  for (const char* f : {"mesh.ply", "esdf.vdb", "esdf.esdf", "held_out.png"})
    EXPECT_TRUE(std::filesystem::exists(out / f)) << f;
  EXPECT_EQ(rep["held_out_image"]["file"], "held_out.png");
  // Bad input: a missing dataset, a malformed workspace, a bad option value.
  r = run("reconstruct /nonexistent/transforms.json --out " + out.string());
  EXPECT_NE(r.status, 0);
  r = run("reconstruct " + (scan / "transforms.json").string() + " --out " + out.string() +
          " --workspace 1,2,3");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("--workspace"), std::string::npos) << r.output;
  r = run("reconstruct " + (scan / "transforms.json").string() + " --out " + out.string() +
          " --unobserved maybe");
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.output.find("unobserved"), std::string::npos) << r.output;
  r = run("reconstruct " + (scan / "transforms.json").string() + " --out " + out.string() +
          " --table-layer 0.2");
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.output.find("--table-layer"), std::string::npos) << r.output;
  r = run("reconstruct " + (scan / "transforms.json").string() + " --out " + out.string() +
          " --roof-fill -1");
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.output.find("--roof-fill"), std::string::npos) << r.output;
  r = run("reconstruct " + (scan / "transforms.json").string() + " --out " + out.string() +
          " --surface-offset 0.1");
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.output.find("--surface-offset"), std::string::npos) << r.output;
}

// A dataset from another tool: no ngpmpc block (no workspace, no metric scale), a frame whose
// image is gone. `--workspace auto` finds the box, the table rules wait for a table plane, the
// missing frame is skipped; a run that finds no surface fails instead of writing an empty map.
TEST(Cli, ForeignDatasetWithAutoWorkspaceAndNoSurfaceIsAnError) {
  const auto scan = kOut / "foreign_scan";
  Result r = renderTinyScan(scan);
  ASSERT_EQ(r.status, 0) << r.output;
  nlohmann::json j = readJson(scan / "transforms.json");
  j.erase("ngpmpc");
  j["frames"].push_back(j["frames"][0]);
  j["frames"].back()["file_path"] = "images/pruned.png";
  std::ofstream(scan / "foreign.json") << j.dump();
  const std::string data = (scan / "foreign.json").string();
  const auto out = kOut / "foreign_recon";
  r = run("reconstruct " + data + " --out " + out.string());
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("--workspace auto"), std::string::npos) << r.output;
  const std::string quick =
      " --iterations 20 --samples-per-batch 8192 --mesh-voxel 0.005 --esdf-voxel 0.01";
  // 20 steps leave a faint field: a low threshold without the haze and floater rules gives it a
  // surface (the plumbing is what is tested here).
  r = run("reconstruct " + data + " --out " + out.string() + " --workspace auto" + quick +
          " --density-threshold 1 --haze-peak 0 --carve-floaters false");
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("workspace auto: ["), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("1 of 7 frames have no image and are skipped"), std::string::npos)
      << r.output;
  const nlohmann::json rep = readJson(out / "report.json");
  EXPECT_EQ(std::string(rep["workspace"]["source"]).rfind("auto: ", 0), 0u) << rep["workspace"];
  EXPECT_FALSE(bool(rep["metric"]));
  // Scaled to a tabletop's size, so that the defaults apply; the factor is reported.
  EXPECT_NE(r.output.find("units: the data has no metric scale"), std::string::npos) << r.output;
  const double side =
      std::max({double(rep["workspace"]["max"][0]) - double(rep["workspace"]["min"][0]),
                double(rep["workspace"]["max"][1]) - double(rep["workspace"]["min"][1]),
                double(rep["workspace"]["max"][2]) - double(rep["workspace"]["min"][2])});
  EXPECT_NEAR(side, 0.75, 1e-6);
  EXPECT_GT(double(rep["nominal_scale"]), 0.0);
  EXPECT_EQ(rep["extraction"]["table_rules"], "if_found");
  ASSERT_EQ(rep["skipped_frames"].size(), 1u);
  EXPECT_EQ(rep["skipped_frames"][0], "images/pruned.png");
  EXPECT_GT(int(rep["mesh"]["triangles"]), 0);
  // No density anywhere reaches the threshold: an error naming why, and no map written.
  std::filesystem::remove_all(out);
  r = run("reconstruct " + data + " --out " + out.string() + " --workspace auto" + quick +
          " --density-threshold 1e7");
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("no surface in the workspace (mesh of 0 triangles"), std::string::npos)
      << r.output;
  EXPECT_FALSE(std::filesystem::exists(out / "esdf.vdb"));
}

const auto centres = ngpmpc::test::cameraCentres;

// COLMAP poses a rendered scan that has no poses of its own; aligned to the arm's (noisy) poses
// the camera centres land within 5 mm of the truth on average. Both of COLMAP's own model
// formats import the same; a folder where COLMAP registers nothing is an error that says so.
TEST(Cli, ColmapPosesAScanAndAlignsItToTheArm) {
  if (system("command -v colmap > /dev/null") != 0)
    GTEST_SKIP() << "colmap is not installed (deploy/install-deps.sh installs it)";
  const auto dir = kOut / "colmap";
  std::filesystem::remove_all(dir);
  Result r = run("render " + kScenes + "tabletop-1.json --out " + (dir / "scan").string() +
                 " --views 24 --profile realistic --true-poses");
  ASSERT_EQ(r.status, 0) << r.output;
  r = run("colmap " + (dir / "scan" / "images").string() + " --out " + (dir / "posed").string() +
          " --align-to " + (dir / "scan" / "transforms.json").string());
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("colmap: 24 of 24 images registered"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("24 of 24 cameras matched"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("camera centres within"), std::string::npos) << r.output;
  const nlohmann::json posed = readJson(dir / "posed" / "transforms.json");
  EXPECT_EQ(posed["camera_model"], "OPENCV");
  EXPECT_EQ(posed["ply_file_path"], "sparse_pc.ply");
  EXPECT_EQ(posed["ngpmpc"]["workspace"],
            readJson(dir / "scan" / "transforms.json")["ngpmpc"]["workspace"]);
  const auto truth = centres(readJson(dir / "scan" / "transforms_true.json"));
  const auto aligned = centres(posed);
  ASSERT_EQ(aligned.size(), 24u);
  double mean = 0;
  for (const auto& [name, c] : aligned) mean += (c - truth.at(name)).norm() / 24;
  RecordProperty("mean_centre_error_mm", std::to_string(1e3 * mean));
  EXPECT_LT(mean, 0.005);
  EXPECT_LT(double(posed["ngpmpc"]["alignment"]["mean_position_residual_m"]), 0.005);
  // The same model in COLMAP's text format, written by COLMAP, imports to the same poses.
  const std::string model = (dir / "posed" / "colmap" / "sparse" / "0").string();
  std::filesystem::create_directories(dir / "text");
  ASSERT_EQ(system(("colmap model_converter --input_path " + model + " --output_path " +
                    (dir / "text").string() + " --output_type TXT > /dev/null 2>&1")
                       .c_str()),
            0);
  r = run("colmap " + (dir / "scan" / "images").string() + " --out " + (dir / "imported").string() +
          " --model " + (dir / "text").string() + " --align-to " +
          (dir / "scan" / "transforms.json").string());
  ASSERT_EQ(r.status, 0) << r.output;
  const auto imported = centres(readJson(dir / "imported" / "transforms.json"));
  for (const auto& [name, c] : aligned) EXPECT_LT((c - imported.at(name)).norm(), 1e-6) << name;
  // Images COLMAP cannot register (four copies of one view: no baseline to triangulate): a
  // clear error with the count.
  std::filesystem::create_directories(dir / "grey");
  for (int i = 0; i < 4; ++i)
    std::filesystem::copy_file(dir / "scan" / "images" / "0000.jpg",
                               dir / "grey" / ("g" + std::to_string(i) + ".jpg"));
  r = run("colmap " + (dir / "grey").string() + " --out " + (dir / "grey_out").string());
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("of 4 images registered"), std::string::npos) << r.output;
  r = run("colmap " + (dir / "grey").string() + " --out " + (dir / "grey_out").string() +
          " --colmap /nonexistent/colmap");
  EXPECT_NE(r.output.find("not found (Debian: apt-get install colmap)"), std::string::npos)
      << r.output;
}

}  // namespace
