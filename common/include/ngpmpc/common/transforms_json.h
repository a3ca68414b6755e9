#pragma once
// instant-ngp / nerfstudio `transforms.json`: one shared pinhole (OPENCV model) and a list of
// frames with camera-to-world 4x4 matrices in OpenGL camera axes. ngpmpc writes metres in the
// robot base frame and keeps its own extras under the "ngpmpc" key, which other tools ignore.
//
// Read as those tools' users expect: the intrinsics global or per frame (one camera: per-frame
// values must agree), focal lengths from `camera_angle_x` / `camera_angle_y` when `fl_x` is
// absent, `w` and `h` from the first frame's image header when absent, instant-ngp's `scale`,
// `offset` and `aabb_scale` (the box its NeRF covers), nerfstudio's `applied_transform` and
// `ply_file_path`. Fisheye and equirectangular models are refused by name.

#include <Eigen/Geometry>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "ngpmpc/common/camera.h"

namespace ngpmpc {

struct ScanFrame {
  std::string file_path;        ///< image, relative to the transforms.json folder
  std::string depth_file_path;  ///< 16-bit depth PNG (integer_depth_scale metres/unit), or ""
  Eigen::Isometry3d T_base_camera = Eigen::Isometry3d::Identity();  ///< OpenCV camera axes
};

struct ScanDataset {
  CameraIntrinsics intrinsics;
  std::vector<ScanFrame> frames;
  double integer_depth_scale = 0.001;               ///< metres per depth-PNG unit
  nlohmann::json extra = nlohmann::json::object();  ///< the "ngpmpc" block
  /// Where instant-ngp's NeRF box lies in this file's frame: its unit cube holds
  /// p_ngp = cycle(p) * scale + offset (cycle: (x, y, z) to (y, z, x); defaults 0.33 and 0.5),
  /// grown `aabb_scale` times about its centre. Set only when the file has `aabb_scale`.
  std::optional<Eigen::AlignedBox3d> ngp_box;
  /// nerfstudio's `applied_transform`: what ns-process-data applied to the original (COLMAP)
  /// world to give this file's frame; identity when absent.
  Eigen::Isometry3d applied_transform = Eigen::Isometry3d::Identity();
  bool has_applied_transform = false;
  std::string ply_file_path;  ///< nerfstudio's sparse points (relative to the file), or ""
};

/// The image of a frame: dir / file_path, or, when that does not exist and the name has no
/// extension (instant-ngp's synthetic scenes), the first of .png, .jpg, .jpeg that does;
/// nullopt when none exists.
std::optional<std::filesystem::path> frameImagePath(const std::filesystem::path& dir,
                                                    const std::string& file_path);

void writeTransformsJson(const std::filesystem::path& path, const ScanDataset& dataset);
/// Throws std::runtime_error naming the file and the JSON field on bad input (missing or
/// non-numeric intrinsics, per-frame intrinsics that differ, an unsupported camera model, a
/// transform that is not 4x4 or not rigid, no frames). Frames whose image is missing are kept
/// (the loaders skip them with a warning).
ScanDataset readTransformsJson(const std::filesystem::path& path);

}  // namespace ngpmpc
