// `ngpmpc colmap`: COLMAP's sparse reconstruction (feature extraction, matching, mapping) run as
// subprocesses on a folder of images, or an existing COLMAP model imported, written as a
// transforms.json dataset with COLMAP's camera and distortion and its sparse points.

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "commands.h"
#include "ngpmpc/common/child_process.h"
#include "ngpmpc/common/colmap_model.h"
#include "ngpmpc/common/number_list.h"
#include "ngpmpc/robot/hand_eye.h"

namespace ngpmpc::cli {
namespace {

std::string onPath(const std::string& name) {
  if (name.find('/') != std::string::npos) return access(name.c_str(), X_OK) == 0 ? name : "";
  const char* path = std::getenv("PATH");
  std::stringstream dirs(path ? path : "/usr/bin:/bin");
  for (std::string dir; std::getline(dirs, dir, ':');) {
    const std::string full = (std::filesystem::path(dir.empty() ? "." : dir) / name).string();
    if (access(full.c_str(), X_OK) == 0) return full;
  }
  return "";
}

std::string lastLine(const std::string& text) {
  size_t end = text.find_last_not_of("\r\n ");
  if (end == std::string::npos) return "";
  const size_t start = text.find_last_of("\r\n", end);
  return text.substr(start == std::string::npos ? 0 : start + 1,
                     end - (start == std::string::npos ? 0 : start + 1) + 1);
}

// Runs one COLMAP step with its log in `log`, printing its latest line every 10 s; throws with
// the log's tail when it fails, unless `may_fail` (then returns the exit status).
int runStep(const std::string& title, const std::vector<std::string>& argv,
            const std::filesystem::path& log, bool may_fail = false) {
  std::printf("colmap %s ...\n", title.c_str());
  const auto start = std::chrono::steady_clock::now();
  ChildProcess p(argv, log.string(), 5.0);
  int status;
  while ((status = p.wait(10.0)) < 0) {
    const double s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    std::printf("colmap %s: %.0f s, %s\n", title.c_str(), s, lastLine(p.log()).c_str());
  }
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (status != 0 && !may_fail) {
    const std::string text = p.log();
    throw std::runtime_error("colmap " + title + " failed (exit status " + std::to_string(status) +
                             ", log " + log.string() +
                             "): " + text.substr(text.size() > 600 ? text.size() - 600 : 0));
  }
  std::printf("colmap %s: %s in %.0f s\n", title.c_str(), status == 0 ? "done" : "failed", s);
  return status;
}

size_t countImages(const std::filesystem::path& dir) {
  size_t n = 0;
  for (const auto& e : std::filesystem::recursive_directory_iterator(dir)) {
    if (!e.is_regular_file()) continue;
    std::string ext = e.path().extension().string();
    for (char& c : ext) c = char(std::tolower(static_cast<unsigned char>(c)));
    n += ext == ".png" || ext == ".jpg" || ext == ".jpeg";
  }
  return n;
}

}  // namespace

Runner addColmapCommand(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "colmap",
      "pose unposed images with COLMAP (or import a COLMAP model) into OUT/transforms.json");
  struct Args {
    std::string images, out, model, colmap = "colmap", camera_model = "OPENCV",
                                    matcher = "sequential", intrinsics;
    std::string align_to, board, board_pose;
    double min_registered = 0.5;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("images", a->images, "folder of the images (PNG or JPEG)")
      ->required()
      ->check(CLI::ExistingDirectory);
  cmd->add_option("--out", a->out, "output folder: transforms.json, sparse_pc.ply, colmap/")
      ->required();
  cmd->add_option("--model", a->model,
                  "import this COLMAP model folder (cameras, images, points3D; .txt or .bin) "
                  "instead of running COLMAP");
  cmd->add_option("--camera-model", a->camera_model, "COLMAP camera model to fit")
      ->check(CLI::IsMember({"OPENCV", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_PINHOLE"}))
      ->capture_default_str();
  cmd->add_option("--matcher", a->matcher,
                  "sequential (a video or a scan in order) or exhaustive (any order, slower)")
      ->check(CLI::IsMember({"sequential", "exhaustive"}))
      ->capture_default_str();
  cmd->add_option("--intrinsics", a->intrinsics,
                  "known camera parameters in COLMAP's order for --camera-model (OPENCV: fx,fy,"
                  "cx,cy,k1,k2,p1,p2), held fixed in bundle adjustment");
  cmd->add_option("--min-registered", a->min_registered,
                  "least share of the images COLMAP must register")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  cmd->add_option("--align-to", a->align_to,
                  "a transforms.json of the same images with metric poses (the arm's forward "
                  "kinematics): COLMAP's poses are aligned to them (Umeyama with scale) and its "
                  "ngpmpc block (workspace, frame) is taken over")
      ->check(CLI::ExistingFile);
  cmd->add_option("--board", a->board,
                  "a ChArUco board seen in the images gives the metric frame: "
                  "SQUARES_X,SQUARES_Y,SQUARE_M,MARKER_M[,DICTIONARY] (OpenCV's aruco; the "
                  "dictionary as cv::aruco's number, default 6: DICT_5X5_250)");
  cmd->add_option("--board-pose", a->board_pose,
                  "with --board: where the board lies in the robot base frame, "
                  "x,y,z,qx,qy,qz,qw (metres; OpenCV's board frame); default: the board's frame");
  cmd->add_option("--colmap", a->colmap, "the COLMAP program")->capture_default_str();
  return [a] {
    if (!a->align_to.empty() && !a->board.empty())
      throw std::runtime_error("--align-to and --board: give one metric frame, not both");
    if (!a->board_pose.empty() && a->board.empty())
      throw std::runtime_error("--board-pose needs --board");
    const std::filesystem::path out = a->out, images = std::filesystem::absolute(a->images);
    std::filesystem::create_directories(out);
    const size_t total = countImages(images);
    if (total == 0) throw std::runtime_error(a->images + ": no PNG or JPEG images");
    std::filesystem::path model_dir = a->model;
    if (model_dir.empty()) {
      const std::string colmap = onPath(a->colmap);
      if (colmap.empty())
        throw std::runtime_error("colmap: '" + a->colmap +
                                 "' not found (Debian: apt-get install colmap), or pass --colmap "
                                 "PATH, or import a model with --model");
      const std::filesystem::path work = std::filesystem::absolute(out / "colmap");
      std::filesystem::remove_all(work);
      std::filesystem::create_directories(work / "sparse");
      const std::string db = (work / "database.db").string();
      std::vector<std::string> extract = {colmap,
                                          "feature_extractor",
                                          "--database_path",
                                          db,
                                          "--image_path",
                                          images.string(),
                                          "--ImageReader.single_camera",
                                          "1",
                                          "--ImageReader.camera_model",
                                          a->camera_model,
                                          "--SiftExtraction.use_gpu",
                                          "0"};
      if (!a->intrinsics.empty()) {
        extract.push_back("--ImageReader.camera_params");
        extract.push_back(a->intrinsics);
      }
      runStep("feature extraction", extract, work / "features.log");
      runStep(
          "matching (" + a->matcher + ")",
          {colmap, a->matcher + "_matcher", "--database_path", db, "--SiftMatching.use_gpu", "0"},
          work / "matching.log");
      std::vector<std::string> map = {
          colmap,         "mapper",        "--database_path", db,
          "--image_path", images.string(), "--output_path",   (work / "sparse").string()};
      if (!a->intrinsics.empty())
        for (const char* o :
             {"--Mapper.ba_refine_focal_length", "--Mapper.ba_refine_principal_point",
              "--Mapper.ba_refine_extra_params"}) {
          map.push_back(o);
          map.push_back("0");
        }
      // The mapper fails when it finds no initial pair: that is "none registered", below.
      const int mapped = runStep("mapping", map, work / "mapping.log", /*may_fail=*/true);
      // The mapper writes one model per connected part (sparse/0, sparse/1, ...): the largest.
      size_t best = 0;
      for (const auto& e : std::filesystem::directory_iterator(work / "sparse")) {
        if (!e.is_directory()) continue;
        const size_t n = readColmapModel(e.path()).images.size();
        if (n > best) best = n, model_dir = e.path();
      }
      if (model_dir.empty()) {
        std::ifstream in(work / "mapping.log");
        std::stringstream log;
        log << in.rdbuf();
        throw std::runtime_error("colmap: 0 of " + std::to_string(total) +
                                 " images registered: the mapper made no model (exit status " +
                                 std::to_string(mapped) + ", '" + lastLine(log.str()) + "'; log " +
                                 (work / "mapping.log").string() + ")");
      }
    }
    const ColmapModel model = readColmapModel(model_dir);
    const size_t registered = model.images.size();
    if (registered < 3 || double(registered) < a->min_registered * double(total))
      throw std::runtime_error("colmap: " + std::to_string(registered) + " of " +
                               std::to_string(total) + " images registered, fewer than " +
                               std::to_string(int(100 * a->min_registered)) +
                               " % (--min-registered) or 3; try --matcher exhaustive or more "
                               "overlap between the images");
    const std::string prefix =
        std::filesystem::relative(images, std::filesystem::absolute(out)).generic_string();
    ScanDataset d = colmapToDataset(model, prefix);
    std::vector<ColmapPoint> points = model.points;
    // A metric frame, from the arm's poses or a board: the poses are aligned, the points follow.
    const auto record = [&](const PoseAlignment& al, const std::string& reference,
                            const char* residual) {
      for (ColmapPoint& p : points) p.xyz = al.apply(p.xyz);
      d.extra["alignment"] = {{"reference", reference},
                              {"residual_of", residual},
                              {"matched", al.matched},
                              {"scale", al.scale},
                              {"mean_position_residual_m", al.mean_position_m},
                              {"max_position_residual_m", al.max_position_m},
                              {"mean_rotation_residual_deg", al.mean_rotation_deg}};
      std::printf(
          "aligned to %s: %d of %zu cameras matched, scale %.5f, %s within %.2f mm mean (%.2f mm "
          "max)\n",
          reference.c_str(), al.matched, d.frames.size(), al.scale, residual,
          1e3 * al.mean_position_m, 1e3 * al.max_position_m);
    };
    if (!a->align_to.empty()) {
      const ScanDataset reference = readTransformsJson(a->align_to);
      record(alignToReference(d, reference), a->align_to, "camera centres");
      for (const char* key : {"workspace", "frame", "units", "scene"})
        if (reference.extra.contains(key)) d.extra[key] = reference.extra[key];
    }
    if (!a->board.empty()) {
      robot::CharucoBoardSpec spec;
      const std::vector<double> v = parseNumberList(a->board, "--board");
      if (v.size() != 4 && v.size() != 5)
        throw std::runtime_error("--board: expected SQUARES_X,SQUARES_Y,SQUARE_M,MARKER_M[,DICT]");
      spec.squares_x = int(v[0]);
      spec.squares_y = int(v[1]);
      spec.square_m = v[2];
      spec.marker_m = v[3];
      if (v.size() == 5) spec.dictionary = int(v[4]);
      if (const std::string e = spec.validate(); !e.empty()) throw std::runtime_error("--" + e);
      Eigen::Isometry3d T_base_board = Eigen::Isometry3d::Identity();
      if (!a->board_pose.empty()) {
        const std::vector<double> p = parseNumberList(a->board_pose, "--board-pose");
        if (p.size() != 7) throw std::runtime_error("--board-pose: expected x,y,z,qx,qy,qz,qw");
        const Eigen::Quaterniond q(p[6], p[3], p[4], p[5]);
        if (!(std::abs(q.norm() - 1) < 1e-3))
          throw std::runtime_error("--board-pose: the quaternion is not of unit length");
        T_base_board.linear() = q.toRotationMatrix();
        T_base_board.translation() = Eigen::Vector3d(p[0], p[1], p[2]);
      }
      record(robot::alignToBoard(d, out, spec, T_base_board), "the ChArUco board " + a->board,
             "its triangulated corners");
      d.extra["frame"] = a->board_pose.empty() ? "ChArUco board" : "robot base";
      d.extra["units"] = "metres";
    }
    double error = 0;
    for (const ColmapPoint& p : model.points) error += p.error;
    d.extra["colmap"] = {{"model", model_dir.string()},
                         {"images", total},
                         {"registered", registered},
                         {"points", model.points.size()},
                         {"mean_reprojection_error_px",
                          model.points.empty() ? 0.0 : error / double(model.points.size())}};
    writePointsPly(out / "sparse_pc.ply", points);
    writeTransformsJson(out / "transforms.json", d);
    {
      // nerfstudio's key for the sparse points, so that `--workspace auto` can use them.
      std::ifstream in(out / "transforms.json");
      nlohmann::json j = nlohmann::json::parse(in);
      j["ply_file_path"] = "sparse_pc.ply";
      std::ofstream o(out / "transforms.json");
      o << j.dump(1) << "\n";
      o.close();
      if (!o) throw std::runtime_error((out / "transforms.json").string() + ": write failed");
    }
    std::printf(
        "colmap: %zu of %zu images registered, %zu points (mean reprojection error %.2f px), "
        "camera %s %dx%d fx %.1f -> %s%s\n",
        registered, total, model.points.size(),
        model.points.empty() ? 0.0 : error / double(model.points.size()),
        model.cameras.at(model.images.front().camera_id).model.c_str(), d.intrinsics.width,
        d.intrinsics.height, d.intrinsics.fx, (out / "transforms.json").c_str(),
        a->align_to.empty() && a->board.empty()
            ? " (not metric: reconstruct with --scale, or align with --align-to or --board)"
            : "");
  };
}

}  // namespace ngpmpc::cli
