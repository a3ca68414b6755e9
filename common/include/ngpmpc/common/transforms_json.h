#pragma once
// instant-ngp / nerfstudio `transforms.json`: one shared pinhole (OPENCV model) and a list of
// frames with camera-to-world 4x4 matrices in OpenGL camera axes. ngpmpc writes metres in the
// robot base frame and keeps its own extras under the "ngpmpc" key, which other tools ignore.

#include <Eigen/Geometry>
#include <filesystem>
#include <nlohmann/json.hpp>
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
};

void writeTransformsJson(const std::filesystem::path& path, const ScanDataset& dataset);
/// Throws std::runtime_error naming the file and the JSON field on bad input (missing or
/// non-numeric intrinsics, a transform that is not 4x4 or not rigid, no frames).
ScanDataset readTransformsJson(const std::filesystem::path& path);

}  // namespace ngpmpc
