#include "ngpmpc/sim/board_views.h"

#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

namespace ngpmpc::sim {

std::vector<BoardView> renderBoardViews(const BoardViewsOptions& o) {
  if (const std::string e = o.board.validate(); !e.empty()) throw std::invalid_argument(e);
  cv::Matx33d px_from_board;
  const cv::Mat board_img = robot::charucoBoardImage(o.board, 80, &px_from_board);
  const CameraIntrinsics& k = o.intrinsics;
  const cv::Matx33d K(k.fx, 0, k.cx - 0.5, 0, k.fy, k.cy - 0.5, 0, 0, 1);
  const Eigen::Vector3d centre =
      o.T_base_board * Eigen::Vector3d(0.5 * o.board.squares_x * o.board.square_m,
                                       0.5 * o.board.squares_y * o.board.square_m, 0);
  std::mt19937_64 rng(o.seed);
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<double> n01;
  std::vector<BoardView> views;
  for (int i = 0; i < o.views; ++i) {
    // On a cap over the board: azimuth around it, 45-80 degrees elevation, 0.3-0.45 m away.
    const double az = 2 * M_PI * (i + 0.5 * u(rng)) / o.views;
    const double el = (45 + 35 * u(rng)) * M_PI / 180;
    const double d = 0.30 + 0.15 * u(rng);
    const Eigen::Vector3d eye =
        centre +
        d * Eigen::Vector3d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
    const Eigen::Vector3d target = centre + 0.02 * Eigen::Vector3d(n01(rng), n01(rng), 0);
    Eigen::Isometry3d T_base_camera = lookAt(eye, target);
    T_base_camera.rotate(Eigen::AngleAxisd((u(rng) - 0.5) * 0.6, Eigen::Vector3d::UnitZ()));
    // The board plane's homography into this camera: pixels = K [r1 r2 t] (x, y, 1).
    const Eigen::Isometry3d T_cam_board = T_base_camera.inverse() * o.T_base_board;
    cv::Matx33d Rt;
    for (int r = 0; r < 3; ++r) {
      Rt(r, 0) = T_cam_board.linear()(r, 0);
      Rt(r, 1) = T_cam_board.linear()(r, 1);
      Rt(r, 2) = T_cam_board.translation()(r);
    }
    const cv::Matx33d H = K * Rt * px_from_board.inv();
    BoardView v;
    cv::warpPerspective(board_img, v.image, H, cv::Size(k.width, k.height), cv::INTER_AREA,
                        cv::BORDER_CONSTANT, cv::Scalar(90));
    cv::GaussianBlur(v.image, v.image, cv::Size(0, 0), 0.6);
    cv::Mat noise(v.image.size(), CV_16S);
    cv::randn(noise, 0, o.noise_grey);
    v.image.convertTo(v.image, CV_16S);
    v.image += noise;
    v.image.convertTo(v.image, CV_8U);
    v.T_base_camera = T_base_camera;
    v.T_base_tcp = T_base_camera * o.T_tcp_camera_true.inverse();
    views.push_back(std::move(v));
  }
  return views;
}

void writeBoardViews(const std::filesystem::path& dir, const BoardViewsOptions& o,
                     const std::vector<BoardView>& views) {
  std::filesystem::create_directories(dir);
  nlohmann::json j;
  const CameraIntrinsics& k = o.intrinsics;
  j["intrinsics"] = {{"width", k.width}, {"height", k.height}, {"fx", k.fx},
                     {"fy", k.fy},       {"cx", k.cx},         {"cy", k.cy}};
  j["board"] = {{"squares_x", o.board.squares_x},
                {"squares_y", o.board.squares_y},
                {"square_m", o.board.square_m},
                {"marker_m", o.board.marker_m},
                {"dictionary", o.board.dictionary}};
  nlohmann::json list = nlohmann::json::array();
  for (size_t i = 0; i < views.size(); ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "%04zu.png", i);
    if (!cv::imwrite((dir / name).string(), views[i].image))
      throw std::runtime_error((dir / name).string() + ": cannot write");
    nlohmann::json T = nlohmann::json::array();
    for (int r = 0; r < 4; ++r) {
      nlohmann::json row = nlohmann::json::array();
      for (int c = 0; c < 4; ++c) row.push_back(views[i].T_base_tcp.matrix()(r, c));
      T.push_back(row);
    }
    list.push_back({{"image", name}, {"T_base_tcp", T}});
  }
  j["views"] = list;
  std::ofstream(dir / "views.json") << j.dump(1) << "\n";
}

}  // namespace ngpmpc::sim
