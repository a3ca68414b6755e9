// `ngpmpc render-board-views`: rendered views of a ChArUco board on the table from a wrist camera
// whose true mounting is off its nominal one, for `ngpmpc-robot calibrate-hand-eye`.

#include <cstdio>

#include "commands.h"
#include "ngpmpc/robot/hand_eye.h"
#include "ngpmpc/robot/scan_planner.h"
#include "ngpmpc/sim/board_views.h"

namespace ngpmpc::cli {

Runner addBoardViewsCommand(CLI::App& app) {
  auto* cmd =
      app.add_subcommand("render-board-views",
                         "ChArUco board views for hand-eye calibration (simulated wrist camera)");
  struct Args {
    std::string out;
    sim::BoardViewsOptions o;
    double offset_mm = 2.0, offset_deg = 0.3;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("--out", a->out, "folder for the images, views.json, hand_eye_true.yaml")
      ->required();
  cmd->add_option("--views", a->o.views, "views")->check(CLI::Range(1, 500))->capture_default_str();
  cmd->add_option("--mount-error-mm", a->offset_mm,
                  "true mounting's offset from the nominal one (translation)")
      ->check(CLI::Range(0.0, 50.0))
      ->capture_default_str();
  cmd->add_option("--mount-error-deg", a->offset_deg, "and rotation")
      ->check(CLI::Range(0.0, 10.0))
      ->capture_default_str();
  cmd->add_option("--seed", a->o.seed, "seed")->capture_default_str();
  return [a] {
    sim::BoardViewsOptions o = a->o;
    o.T_base_board.translation() = Eigen::Vector3d(0.35, -0.14, 0.0005);
    // Face up: the board frame (x along the rows, y down the page) has its z into the table.
    o.T_base_board.rotate(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()));
    o.T_tcp_camera_true = robot::ScanPlanOptions::defaultHandEye();
    o.T_tcp_camera_true.translation() +=
        0.001 * a->offset_mm * Eigen::Vector3d(0.6, -0.48, 0.64);  // unit vector
    o.T_tcp_camera_true.rotate(
        Eigen::AngleAxisd(a->offset_deg * M_PI / 180, Eigen::Vector3d(1, 2, -1).normalized()));
    const auto views = sim::renderBoardViews(o);
    sim::writeBoardViews(a->out, o, views);
    robot::HandEyeResult truth;
    truth.T_tcp_camera = o.T_tcp_camera_true;
    robot::saveHandEye(std::filesystem::path(a->out) / "hand_eye_true.yaml", "panda", "wrist",
                       truth);
    std::printf("%zu board views -> %s (true mounting in hand_eye_true.yaml)\n", views.size(),
                a->out.c_str());
  };
}

}  // namespace ngpmpc::cli
