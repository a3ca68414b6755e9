#pragma once
// A COLMAP sparse model (cameras, images, points3D; text or binary, as `colmap mapper` and
// `colmap model_converter` write them) and its conversion to a transforms.json dataset.
//
// COLMAP's image poses are world-to-camera (x_cam = R(q) x_world + t, OpenCV camera axes); a
// dataset stores camera-to-world. The camera models with an exact pinhole-plus-OpenCV-distortion
// equivalent are read (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV with
// k4 = k5 = k6 = 0); fisheye and the rest are refused by name.

#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/common/transforms_json.h"

namespace ngpmpc {

struct ColmapCamera {
  uint32_t id = 0;
  std::string model;  ///< COLMAP's name, e.g. "OPENCV"
  int width = 0, height = 0;
  std::vector<double> params;
};

struct ColmapImage {
  uint32_t id = 0;
  Eigen::Quaterniond q_cam_world = Eigen::Quaterniond::Identity();
  Eigen::Vector3d t_cam_world = Eigen::Vector3d::Zero();
  uint32_t camera_id = 0;
  std::string name;  ///< relative to the image folder COLMAP was given
  /// Camera-to-world pose in OpenCV camera axes.
  Eigen::Isometry3d cameraToWorld() const;
};

struct ColmapPoint {
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
  std::array<uint8_t, 3> rgb{};
  double error = 0;      ///< mean reprojection error, pixels
  int track_length = 0;  ///< how many images see it
};

struct ColmapModel {
  std::map<uint32_t, ColmapCamera> cameras;
  std::vector<ColmapImage> images;  ///< registered images, in the file's order
  std::vector<ColmapPoint> points;
};

/// Reads DIR/{cameras,images,points3D}.txt, or the .bin files when there is no cameras.txt.
/// Throws std::runtime_error naming the file, the record and the field.
ColmapModel readColmapModel(const std::filesystem::path& dir);
/// Writes the model as COLMAP's text files into `dir` (created).
void writeColmapText(const std::filesystem::path& dir, const ColmapModel& model);

/// The intrinsics of a COLMAP camera; throws naming the model when it has no pinhole-plus-
/// OpenCV-distortion equivalent.
CameraIntrinsics colmapIntrinsics(const ColmapCamera& camera);

/// The dataset of a model: one camera (several cameras must have the same intrinsics), the
/// registered images sorted by name with `image_prefix` before each name (the image folder
/// relative to where transforms.json will be written), poses camera-to-world.
ScanDataset colmapToDataset(const ColmapModel& model, const std::string& image_prefix);

/// A similarity transform x' = scale R x + t that puts one set of camera poses onto another
/// (Umeyama's least squares on the camera centres), with the residuals after it.
struct PoseAlignment {
  double scale = 1;
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  int matched = 0;
  double mean_position_m = 0, max_position_m = 0;  ///< camera centres after the alignment
  double mean_rotation_deg = 0;                    ///< camera orientations after it
  Eigen::Isometry3d apply(const Eigen::Isometry3d& T_world_camera) const;
  Eigen::Vector3d apply(const Eigen::Vector3d& p) const { return scale * (R * p) + t; }
};

/// The similarity that best maps `src` onto `dst` in least squares (Umeyama 1991); residuals
/// left at 0. Throws for fewer than 3 pairs or collinear points.
PoseAlignment fitSimilarity(const std::vector<Eigen::Vector3d>& src,
                            const std::vector<Eigen::Vector3d>& dst);

/// Aligns `dataset`'s poses to `reference`'s (e.g. COLMAP's to the arm's forward kinematics),
/// matching frames by the file name of their image (the folders may differ), and applies it to
/// `dataset`. Throws when fewer than 3 frames match or their centres are (nearly) collinear.
PoseAlignment alignToReference(ScanDataset& dataset, const ScanDataset& reference);

/// Points as a binary little-endian PLY (float x, y, z; uchar red, green, blue), as nerfstudio's
/// sparse_pc.ply; and back (ASCII or binary little-endian, any float or integer property types,
/// x, y and z required).
void writePointsPly(const std::filesystem::path& path, const std::vector<ColmapPoint>& points);
std::vector<Eigen::Vector3d> readPointsPly(const std::filesystem::path& path);

}  // namespace ngpmpc
