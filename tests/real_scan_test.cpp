// The real-scan path end to end, with nothing from the arm: a scene with a ChArUco board on the
// table is rendered (realistic profile, 120 views), the images alone are posed by `ngpmpc colmap`
// in the board's frame (placed in the base frame by the board's pose, as a user who measured it
// would give), reconstructed, and scored. The aligned camera centres must lie within 5 mm of the
// truth on average and Table I within the paper's 8k row.
//
// About 15 minutes on 2 cores (COLMAP's matching is half of it), so it is not in the default
// suite: `make real-scan-check` runs it, and -DNGPMPC_REAL_SCAN_TEST=ON registers it with ctest
// (label realscan). NGPMPC_REAL_SCAN_SCENE names another scene file (its first object with the
// `charuco` texture is the board), NGPMPC_REAL_SCAN_VIEWS another view count and
// NGPMPC_REAL_SCAN_CLI another ngpmpc binary.

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <string>

#include "cli_run.h"
#include "ngpmpc/sim/metrics.h"
#include "ngpmpc/sim/scene.h"
#include "number_text.h"

namespace {

namespace fs = std::filesystem;
using ngpmpc::test::readJson;

std::string env(const char* name, const std::string& fallback) {
  const char* v = std::getenv(name);
  return v && *v ? v : fallback;
}

ngpmpc::test::CliResult run(const std::string& args) {
  const std::string cli = env("NGPMPC_REAL_SCAN_CLI", NGPMPC_CLI);
  std::printf("%s %s\n", cli.c_str(), args.c_str());
  std::fflush(stdout);
  return ngpmpc::test::runCli(cli, args);
}

// The board printed by the renderer's `charuco` texture, in OpenCV's board frame: its corner at
// (-W/2, +H/2) on the object's top face, x along the object's x, z into the object.
struct SceneBoard {
  std::string spec;  ///< the --board argument
  std::string pose;  ///< the --board-pose argument: x,y,z,qx,qy,qz,qw in the base frame
};

std::optional<SceneBoard> findBoard(const ngpmpc::sim::Scene& scene) {
  for (const ngpmpc::sim::SceneObject& o : scene.objects) {
    const ngpmpc::sim::Material& m = o.material;
    if (m.texture != ngpmpc::sim::TextureKind::kCharuco) continue;
    const double w = m.board_squares_x * m.board_square_m, h = m.board_squares_y * m.board_square_m;
    Eigen::Isometry3d T_obj_board = Eigen::Isometry3d::Identity();
    T_obj_board.translation() = Eigen::Vector3d(-w / 2, h / 2, o.shape->bounds().max().z());
    T_obj_board.linear() = Eigen::Vector3d(1, -1, -1).asDiagonal();
    const Eigen::Isometry3d T_base_board = o.T_base_object * T_obj_board;
    const Eigen::Quaterniond q(T_base_board.linear());
    Eigen::VectorXd pose(7), spec(4);
    const Eigen::Vector3d t = T_base_board.translation();
    pose << t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w();
    spec << m.board_squares_x, m.board_squares_y, m.board_square_m, m.board_marker_m;
    return SceneBoard{ngpmpc::test::joinNumbers(spec) + "," + std::to_string(m.board_dictionary),
                      ngpmpc::test::joinNumbers(pose)};
  }
  return std::nullopt;
}

TEST(RealScan, BoardScenePosedByColmapIsWithinThePapersRow) {
  if (system("command -v colmap > /dev/null") != 0)
    GTEST_SKIP() << "colmap is not installed (deploy/install-deps.sh installs it)";
  const std::string scene_path =
      env("NGPMPC_REAL_SCAN_SCENE",
          std::string(NGPMPC_SOURCE_DIR) + "/bench/scenes/tabletop-1-board.json");
  const std::string views = env("NGPMPC_REAL_SCAN_VIEWS", "120");
  const ngpmpc::sim::Scene scene = ngpmpc::sim::loadScene(scene_path);
  const std::optional<SceneBoard> board = findBoard(scene);
  ASSERT_TRUE(board.has_value()) << scene_path << " has no object with the charuco texture";
  const fs::path dir = fs::temp_directory_path() / "ngpmpc_real_scan_test";
  fs::remove_all(dir);

  ngpmpc::test::CliResult r = run("render " + scene_path + " --out " + (dir / "scan").string() +
                                  " --views " + views + " --profile realistic --true-poses");
  ASSERT_EQ(r.status, 0) << r.output;
  // The arm's poses are not used: the images alone go to COLMAP.
  r = run("colmap " + (dir / "scan" / "images").string() + " --out " + (dir / "posed").string() +
          " --board " + board->spec + " --board-pose " + board->pose);
  ASSERT_EQ(r.status, 0) << r.output;
  std::printf("%s", r.output.c_str());

  const auto truth = ngpmpc::test::cameraCentres(readJson(dir / "scan" / "transforms_true.json"));
  const auto posed = ngpmpc::test::cameraCentres(readJson(dir / "posed" / "transforms.json"));
  ASSERT_GE(posed.size(), truth.size() * 9 / 10) << "COLMAP registered too few views";
  double mean = 0, worst = 0;
  for (const auto& [name, c] : posed) {
    const double e = (c - truth.at(name)).norm();
    mean += e / posed.size();
    worst = std::max(worst, e);
  }
  std::printf("camera centres against the truth: mean %.2f mm, max %.2f mm over %zu views\n",
              1e3 * mean, 1e3 * worst, posed.size());
  RecordProperty("mean_centre_error_mm", std::to_string(1e3 * mean));
  EXPECT_LT(mean, 0.005);

  Eigen::VectorXd box(6);
  const Eigen::Vector3d &lo = scene.workspace_min, &hi = scene.workspace_max;
  box << lo.x(), lo.y(), lo.z(), hi.x(), hi.y(), hi.z();
  r = run("reconstruct " + (dir / "posed" / "transforms.json").string() + " --out " +
          (dir / "recon").string() + " --workspace " + ngpmpc::test::joinNumbers(box));
  ASSERT_EQ(r.status, 0) << r.output;
  r = run("eval-esdf " + scene_path + " " + (dir / "recon" / "esdf.vdb").string() + " --json " +
          (dir / "table1.json").string());
  ASSERT_EQ(r.status, 0) << r.output;
  const nlohmann::json t1 = readJson(dir / "table1.json");
  for (const ngpmpc::sim::PaperRowEntry& e : ngpmpc::sim::kPaperRow) {
    ASSERT_TRUE(t1[e.metric].is_number()) << e.metric << " is " << t1[e.metric];
    const double v = t1[e.metric];
    std::printf("%s %.3f (paper %.1f)\n", e.metric, v, e.value);
    RecordProperty(e.metric, std::to_string(v));
    EXPECT_LE(v, e.value) << e.metric;
  }
}

}  // namespace
