// `ngpmpc-robot calibrate-hand-eye`: the wrist camera's mounting from views of a ChArUco board
// (a folder of images with the tool pose of each, as `ngpmpc render-board-views` writes it, or as
// a capture run with the real camera does), written into the robot's cameras.yaml.

#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "ngpmpc/robot/hand_eye.h"
#include "remote_reconstruct.h"

namespace ngpmpc::robot {

std::function<int()> addCalibrateCommand(CLI::App& app) {
  CLI::App* cmd =
      app.add_subcommand("calibrate-hand-eye",
                         "estimate the camera's pose in the tool frame from ChArUco board views");
  struct Args {
    std::string views, out, camera = "wrist", robot = "panda";
    double max_residual_mm = 5;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("--views", a->views, "folder with views.json and its images")
      ->required()
      ->check(CLI::ExistingDirectory);
  cmd->add_option("--out", a->out, "cameras.yaml to write the entry into")->required();
  cmd->add_option("--camera", a->camera, "camera name of the entry")->capture_default_str();
  cmd->add_option("--robot", a->robot, "robot name")->capture_default_str();
  cmd->add_option("--max-residual-mm", a->max_residual_mm,
                  "refuse to write a calibration whose residual exceeds this")
      ->capture_default_str();
  return [cmd, a]() -> int {
    if (!cmd->parsed()) return -1;
    const std::filesystem::path dir(a->views);
    std::ifstream in(dir / "views.json");
    if (!in) throw std::runtime_error("--views: no views.json in " + a->views);
    const nlohmann::json j = nlohmann::json::parse(in);
    CameraIntrinsics k;
    const nlohmann::json& ki = j.at("intrinsics");
    k.width = ki.at("width");
    k.height = ki.at("height");
    k.fx = ki.at("fx");
    k.fy = ki.at("fy");
    k.cx = ki.at("cx");
    k.cy = ki.at("cy");
    CharucoBoardSpec board;
    const nlohmann::json& b = j.at("board");
    board.squares_x = b.at("squares_x");
    board.squares_y = b.at("squares_y");
    board.square_m = b.at("square_m");
    board.marker_m = b.at("marker_m");
    board.dictionary = b.at("dictionary");
    std::vector<HandEyeView> views;
    for (const nlohmann::json& v : j.at("views")) {
      HandEyeView hv;
      for (int r = 0; r < 4; ++r)
        for (int c = 0; c < 4; ++c) hv.T_base_tcp.matrix()(r, c) = v.at("T_base_tcp")[r][c];
      const std::string image = (dir / v.at("image").get<std::string>()).string();
      hv.image = cv::imread(image, cv::IMREAD_GRAYSCALE);
      if (hv.image.empty()) throw std::runtime_error("--views: cannot read " + image);
      views.push_back(std::move(hv));
    }
    const HandEyeResult r = calibrateHandEye(views, k, board);
    const Eigen::Vector3d t = r.T_tcp_camera.translation();
    spdlog::info(
        "hand-eye: {} of {} views used; T_tcp_camera translation ({:.4f}, {:.4f}, {:.4f}) m; "
        "residual {:.3f} mm / {:.4f} deg RMS, {:.3f} mm / {:.4f} deg worst",
        r.views_used, views.size(), t.x(), t.y(), t.z(), r.residual_mm, r.residual_deg,
        r.max_residual_mm, r.max_residual_deg);
    if (r.residual_mm > a->max_residual_mm)
      throw std::runtime_error("hand-eye: residual " + std::to_string(r.residual_mm) +
                               " mm exceeds --max-residual-mm " +
                               std::to_string(a->max_residual_mm) + "; nothing written");
    saveHandEye(a->out, a->robot, a->camera, r);
    spdlog::info("written: {} (cameras.{})", a->out, a->camera);
    return 0;
  };
}

}  // namespace ngpmpc::robot
