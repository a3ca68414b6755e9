#include "ngpmpc/robot/hand_eye.h"

#include <yaml-cpp/yaml.h>

#include <Eigen/Eigenvalues>
#include <cmath>
#include <fstream>
#include <map>
#include <opencv2/aruco/charuco.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace ngpmpc::robot {

namespace {

cv::Ptr<cv::aruco::CharucoBoard> makeBoard(const CharucoBoardSpec& b) {
  return cv::aruco::CharucoBoard::create(b.squares_x, b.squares_y, float(b.square_m),
                                         float(b.marker_m),
                                         cv::aruco::getPredefinedDictionary(b.dictionary));
}

double angleDeg(const Eigen::Matrix3d& R) { return Eigen::AngleAxisd(R).angle() * 180.0 / M_PI; }

}  // namespace

std::string CharucoBoardSpec::validate() const {
  if (squares_x < 3 || squares_y < 3) return "board: at least 3 x 3 squares";
  if (!(square_m > 0) || !(marker_m > 0) || marker_m >= square_m)
    return "board: 0 < marker_m < square_m";
  if (dictionary < 0 || dictionary > 20) return "board: unknown dictionary";
  return "";
}

cv::Mat charucoBoardImage(const CharucoBoardSpec& spec, int px, cv::Matx33d* pixels_from_board) {
  const auto board = makeBoard(spec);
  const cv::Size size((spec.squares_x + 2) * px, (spec.squares_y + 2) * px);
  cv::Mat img;
  board->draw(size, img, px, 1);
  // The drawing's own layout, measured: detect its markers and fit board metres to pixels.
  std::vector<int> ids;
  std::vector<std::vector<cv::Point2f>> corners;
  cv::aruco::detectMarkers(img, board->dictionary, corners, ids);
  std::vector<cv::Point2f> board_xy, image_xy;
  for (size_t m = 0; m < ids.size(); ++m) {
    const auto it = std::find(board->ids.begin(), board->ids.end(), ids[m]);
    if (it == board->ids.end()) continue;
    const auto& obj = board->objPoints[size_t(it - board->ids.begin())];
    for (int c = 0; c < 4; ++c) {
      board_xy.emplace_back(obj[size_t(c)].x, obj[size_t(c)].y);
      image_xy.push_back(corners[m][size_t(c)]);
    }
  }
  if (board_xy.size() < 8) throw std::runtime_error("board image: its markers are not detected");
  const cv::Mat H = cv::findHomography(board_xy, image_xy);
  if (pixels_from_board) *pixels_from_board = cv::Matx33d(H);
  return img;
}

namespace {

cv::Matx33d cameraMatrix(const CameraIntrinsics& k) {
  return cv::Matx33d(k.fx, 0, k.cx - 0.5, 0, k.fy, k.cy - 0.5, 0, 0, 1);  // OpenCV: centre at 0
}
cv::Mat distortion(const CameraIntrinsics& k) {
  return (cv::Mat_<double>(1, 5) << k.k1, k.k2, k.p1, k.p2, k.k3);
}

// The ChArUco corners in an image: their ids and pixels (OpenCV's convention, the first pixel's
// centre at 0).
void charucoCorners(const cv::Mat& image, const CameraIntrinsics& k,
                    const cv::Ptr<cv::aruco::CharucoBoard>& board, std::vector<int>* charuco_ids,
                    std::vector<cv::Point2f>* charuco_corners) {
  cv::Mat grey = image;
  if (grey.channels() == 3) cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
  std::vector<int> ids;
  std::vector<std::vector<cv::Point2f>> corners;
  cv::aruco::detectMarkers(grey, board->dictionary, corners, ids);
  charuco_ids->clear();
  charuco_corners->clear();
  if (!ids.empty())
    cv::aruco::interpolateCornersCharuco(corners, ids, grey, board, *charuco_corners, *charuco_ids,
                                         cameraMatrix(k), distortion(k));
}

}  // namespace

std::optional<Eigen::Isometry3d> boardPoseInCamera(const cv::Mat& image, const CameraIntrinsics& k,
                                                   const CharucoBoardSpec& spec) {
  const auto board = makeBoard(spec);
  std::vector<cv::Point2f> charuco_corners;
  std::vector<int> charuco_ids;
  charucoCorners(image, k, board, &charuco_ids, &charuco_corners);
  cv::Vec3d rvec, tvec;
  if (charuco_ids.size() < 8 ||
      !cv::aruco::estimatePoseCharucoBoard(charuco_corners, charuco_ids, board, cameraMatrix(k),
                                           distortion(k), rvec, tvec))
    return std::nullopt;
  cv::Mat R;
  cv::Rodrigues(rvec, R);
  Eigen::Matrix3d Re;
  cv::cv2eigen(R, Re);
  Eigen::Isometry3d Tcb = Eigen::Isometry3d::Identity();
  Tcb.linear() = Re;
  Tcb.translation() = Eigen::Vector3d(tvec[0], tvec[1], tvec[2]);
  return Tcb;
}

PoseAlignment alignToBoard(ScanDataset& dataset, const std::filesystem::path& dir,
                           const CharucoBoardSpec& spec, const Eigen::Isometry3d& T_base_board) {
  if (const std::string e = spec.validate(); !e.empty()) throw std::invalid_argument(e);
  const auto board = makeBoard(spec);
  const CameraIntrinsics& k = dataset.intrinsics;
  // Each corner's rays from every image that sees it, in the dataset's frame.
  std::map<int, std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>>> rays;
  int images = 0;
  for (const ScanFrame& f : dataset.frames) {
    const std::optional<std::filesystem::path> path = frameImagePath(dir, f.file_path);
    if (!path) continue;
    const cv::Mat grey = cv::imread(path->string(), cv::IMREAD_GRAYSCALE);
    if (grey.empty()) continue;
    std::vector<int> ids;
    std::vector<cv::Point2f> px;
    charucoCorners(grey, k, board, &ids, &px);
    if (ids.empty()) continue;
    ++images;
    for (size_t c = 0; c < ids.size(); ++c) {
      const Eigen::Vector3d d = k.ray(Eigen::Vector2d(px[c].x + 0.5, px[c].y + 0.5)).normalized();
      rays[ids[c]].emplace_back(f.T_base_camera.translation(), f.T_base_camera.linear() * d);
    }
  }
  // Triangulated corners (the point nearest a corner's rays, from 2 or more images whose rays
  // are not parallel) against where the board has them.
  std::vector<Eigen::Vector3d> src, dst;
  for (const auto& [id, r] : rays) {
    if (r.size() < 2) continue;
    Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    for (const auto& [o, d] : r) {
      const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() - d * d.transpose();
      A += P;
      b += P * o;
    }
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(A);
    if (!(eig.eigenvalues()[0] > 1e-4 * double(r.size()))) continue;  // under 1 deg apart
    src.push_back(A.ldlt().solve(b));
    const cv::Point3f& c = board->chessboardCorners[size_t(id)];
    dst.push_back(T_base_board * Eigen::Vector3d(c.x, c.y, c.z));
  }
  if (src.size() < 4)
    throw std::runtime_error("board: found in " + std::to_string(images) + " of " +
                             std::to_string(dataset.frames.size()) + " images, " +
                             std::to_string(src.size()) +
                             " of its corners seen from 2 or more; at least 4 corners are needed");
  PoseAlignment a = fitSimilarity(src, dst);
  for (ScanFrame& f : dataset.frames) f.T_base_camera = a.apply(f.T_base_camera);
  // Residuals: the triangulated corners against the board, after the alignment.
  for (size_t i = 0; i < src.size(); ++i) {
    const double e = (a.apply(src[i]) - dst[i]).norm();
    a.mean_position_m += e / double(src.size());
    a.max_position_m = std::max(a.max_position_m, e);
  }
  a.matched = images;
  return a;
}

HandEyeResult calibrateHandEye(const std::vector<HandEyeView>& views, const CameraIntrinsics& k,
                               const CharucoBoardSpec& spec) {
  if (const std::string e = spec.validate(); !e.empty()) throw std::invalid_argument(e);
  HandEyeResult r;
  std::vector<cv::Mat> R_gripper, t_gripper, R_target, t_target;
  std::vector<Eigen::Isometry3d> T_base_tcp, T_cam_board;
  for (size_t v = 0; v < views.size(); ++v) {
    const std::optional<Eigen::Isometry3d> found = boardPoseInCamera(views[v].image, k, spec);
    if (!found) {
      r.rejected.push_back(int(v));
      continue;
    }
    const Eigen::Isometry3d& Tcb = *found;
    cv::Mat R, tvec;
    cv::eigen2cv(Eigen::Matrix3d(Tcb.linear()), R);
    cv::eigen2cv(Eigen::Vector3d(Tcb.translation()), tvec);
    T_cam_board.push_back(Tcb);
    T_base_tcp.push_back(views[v].T_base_tcp);
    cv::Mat Rg, tg;
    cv::eigen2cv(Eigen::Matrix3d(views[v].T_base_tcp.linear()), Rg);
    cv::eigen2cv(Eigen::Vector3d(views[v].T_base_tcp.translation()), tg);
    R_gripper.push_back(Rg);
    t_gripper.push_back(tg);
    R_target.push_back(R);
    t_target.push_back(tvec);
  }
  r.views_used = int(T_cam_board.size());
  if (r.views_used < 3)
    throw std::runtime_error("hand-eye: the board was found in " + std::to_string(r.views_used) +
                             " of " + std::to_string(views.size()) +
                             " views; at least 3 are needed (8 corners or more each)");
  cv::Mat R_cam, t_cam;
  cv::calibrateHandEye(R_gripper, t_gripper, R_target, t_target, R_cam, t_cam,
                       cv::CALIB_HAND_EYE_PARK);
  Eigen::Matrix3d Rx;
  Eigen::Vector3d tx;
  cv::cv2eigen(R_cam, Rx);
  cv::cv2eigen(t_cam, tx);
  r.T_tcp_camera.linear() = Rx;
  r.T_tcp_camera.translation() = tx;

  // Residual: the board pose in the base frame each view implies, against their mean.
  std::vector<Eigen::Isometry3d> boards;
  Eigen::Vector3d mean_t = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q0;
  Eigen::Vector4d mean_q = Eigen::Vector4d::Zero();
  for (size_t i = 0; i < T_cam_board.size(); ++i) {
    boards.push_back(T_base_tcp[i] * r.T_tcp_camera * T_cam_board[i]);
    mean_t += boards.back().translation();
    Eigen::Quaterniond q(boards.back().linear());
    if (i == 0) q0 = q;
    if (q.dot(q0) < 0) q.coeffs() *= -1;
    mean_q += q.coeffs();
  }
  mean_t /= double(boards.size());
  r.T_base_board.linear() = Eigen::Quaterniond(mean_q.normalized()).toRotationMatrix();
  r.T_base_board.translation() = mean_t;
  double se_t = 0, se_r = 0;
  for (const Eigen::Isometry3d& b : boards) {
    const double dt = 1000 * (b.translation() - mean_t).norm();
    const double dr = angleDeg(r.T_base_board.linear().transpose() * b.linear());
    se_t += dt * dt;
    se_r += dr * dr;
    r.max_residual_mm = std::max(r.max_residual_mm, dt);
    r.max_residual_deg = std::max(r.max_residual_deg, dr);
  }
  r.residual_mm = std::sqrt(se_t / double(boards.size()));
  r.residual_deg = std::sqrt(se_r / double(boards.size()));
  return r;
}

Eigen::Isometry3d loadHandEye(const std::filesystem::path& path, const std::string& camera) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path.string());
  } catch (const std::exception& e) {
    throw std::runtime_error(path.string() + ": " + e.what());
  }
  const YAML::Node c = root["cameras"][camera];
  if (!c) throw std::runtime_error(path.string() + ": no camera '" + camera + "' under cameras");
  const YAML::Node t = c["T_tcp_camera"]["translation_m"], q = c["T_tcp_camera"]["quaternion_xyzw"];
  if (!t || !t.IsSequence() || t.size() != 3 || !q || !q.IsSequence() || q.size() != 4)
    throw std::runtime_error(path.string() + ": cameras." + camera +
                             ".T_tcp_camera needs translation_m (3) and quaternion_xyzw (4)");
  Eigen::Quaterniond quat(q[3].as<double>(), q[0].as<double>(), q[1].as<double>(),
                          q[2].as<double>());
  if (std::abs(quat.norm() - 1) > 1e-3)
    throw std::runtime_error(path.string() + ": cameras." + camera +
                             ".T_tcp_camera.quaternion_xyzw is not a unit quaternion");
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = quat.normalized().toRotationMatrix();
  T.translation() = Eigen::Vector3d(t[0].as<double>(), t[1].as<double>(), t[2].as<double>());
  return T;
}

void saveHandEye(const std::filesystem::path& path, const std::string& robot,
                 const std::string& camera, const HandEyeResult& r) {
  YAML::Node root;
  if (std::filesystem::exists(path)) root = YAML::LoadFile(path.string());
  root["robot"] = robot;
  const Eigen::Quaterniond q(r.T_tcp_camera.linear());
  const Eigen::Vector3d t = r.T_tcp_camera.translation();
  YAML::Node c;
  c["T_tcp_camera"]["translation_m"] = std::vector<double>{t.x(), t.y(), t.z()};
  c["T_tcp_camera"]["quaternion_xyzw"] = std::vector<double>{q.x(), q.y(), q.z(), q.w()};
  c["calibration"]["views_used"] = r.views_used;
  c["calibration"]["residual_mm"] = r.residual_mm;
  c["calibration"]["residual_deg"] = r.residual_deg;
  root["cameras"][camera] = c;
  std::ofstream out(path);
  out << "# Hand-eye transforms: the camera pose in the tool frame (OpenCV camera axes).\n"
      << root << "\n";
}

}  // namespace ngpmpc::robot
