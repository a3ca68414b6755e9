#include "ngpmpc/common/transforms_json.h"

#include <cmath>
#include <fstream>
#include <stdexcept>

namespace ngpmpc {
namespace {

using nlohmann::json;

[[noreturn]] void fail(const std::filesystem::path& path, const std::string& field,
                       const std::string& what) {
  throw std::runtime_error(path.string() + ": " + field + ": " + what);
}

double number(const std::filesystem::path& path, const json& j, const std::string& key,
              const std::string& where, const double* fallback = nullptr) {
  if (!j.contains(key)) {
    if (fallback) return *fallback;
    fail(path, where + key, "missing");
  }
  if (!j[key].is_number()) fail(path, where + key, "must be a number");
  const double v = j[key].get<double>();
  if (!std::isfinite(v)) fail(path, where + key, "must be finite");
  return v;
}

}  // namespace

void writeTransformsJson(const std::filesystem::path& path, const ScanDataset& d) {
  const CameraIntrinsics& k = d.intrinsics;
  json j;
  j["camera_model"] = "OPENCV";
  j["fl_x"] = k.fx;
  j["fl_y"] = k.fy;
  j["cx"] = k.cx;
  j["cy"] = k.cy;
  j["w"] = k.width;
  j["h"] = k.height;
  j["k1"] = k.k1;
  j["k2"] = k.k2;
  j["k3"] = k.k3;
  j["p1"] = k.p1;
  j["p2"] = k.p2;
  j["integer_depth_scale"] = d.integer_depth_scale;
  j["frames"] = json::array();
  for (const ScanFrame& f : d.frames) {
    const Eigen::Matrix4d m = (f.T_base_camera * glFromCv()).matrix();
    json rows = json::array();
    for (int r = 0; r < 4; ++r) rows.push_back({m(r, 0), m(r, 1), m(r, 2), m(r, 3)});
    json frame = {{"file_path", f.file_path}, {"transform_matrix", rows}};
    if (!f.depth_file_path.empty()) frame["depth_file_path"] = f.depth_file_path;
    j["frames"].push_back(frame);
  }
  j["ngpmpc"] = d.extra;
  std::ofstream out(path);
  if (!out) throw std::runtime_error(path.string() + ": cannot open for writing");
  out << j.dump(1) << "\n";
  out.close();  // the last buffered bytes: a full disk shows here
  if (!out) throw std::runtime_error(path.string() + ": write failed");
}

ScanDataset readTransformsJson(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path.string() + ": cannot open");
  json j;
  try {
    j = json::parse(in);
  } catch (const json::exception& e) {  // syntax, and numbers beyond a double (out_of_range)
    throw std::runtime_error(path.string() + ": not valid JSON: " + e.what());
  }
  if (!j.is_object()) fail(path, "(root)", "must be an object");
  ScanDataset d;
  // Pinhole with OpenCV's radial-tangential distortion is what this reader models; fisheye and
  // equirectangular cameras are refused rather than read as something else.
  if (j.contains("camera_model")) {
    const json& m = j["camera_model"];
    if (!m.is_string() || (m.get<std::string>() != "OPENCV" && m.get<std::string>() != "PINHOLE" &&
                           m.get<std::string>() != "SIMPLE_PINHOLE"))
      fail(
          path, "camera_model",
          "unsupported camera model " + m.dump() + " (supported: OPENCV, PINHOLE, SIMPLE_PINHOLE)");
  }
  CameraIntrinsics& k = d.intrinsics;
  const double zero = 0.0;
  k.width = int(number(path, j, "w", ""));
  k.height = int(number(path, j, "h", ""));
  k.fx = number(path, j, "fl_x", "");
  const double fy_default = k.fx;
  k.fy = number(path, j, "fl_y", "", &fy_default);
  const double cx_default = 0.5 * k.width, cy_default = 0.5 * k.height;
  k.cx = number(path, j, "cx", "", &cx_default);
  k.cy = number(path, j, "cy", "", &cy_default);
  k.k1 = number(path, j, "k1", "", &zero);
  k.k2 = number(path, j, "k2", "", &zero);
  k.k3 = number(path, j, "k3", "", &zero);
  k.p1 = number(path, j, "p1", "", &zero);
  k.p2 = number(path, j, "p2", "", &zero);
  if (const std::string err = k.validate(); !err.empty()) fail(path, "intrinsics", err);
  const double depth_default = 0.001;
  d.integer_depth_scale = number(path, j, "integer_depth_scale", "", &depth_default);
  if (!j.contains("frames") || !j["frames"].is_array() || j["frames"].empty())
    fail(path, "frames", "must be a non-empty array");
  for (size_t n = 0; n < j["frames"].size(); ++n) {
    const json& f = j["frames"][n];
    const std::string where = "frames[" + std::to_string(n) + "].";
    if (!f.is_object() || !f.contains("file_path") || !f["file_path"].is_string())
      fail(path, where + "file_path", "missing or not a string");
    ScanFrame frame;
    frame.file_path = f["file_path"].get<std::string>();
    if (f.contains("depth_file_path") && f["depth_file_path"].is_string())
      frame.depth_file_path = f["depth_file_path"].get<std::string>();
    const json& m = f.value("transform_matrix", json());
    if (!m.is_array() || (m.size() != 4 && m.size() != 3))
      fail(path, where + "transform_matrix", "must be a 4x4 (or 3x4) array");
    Eigen::Matrix4d M = Eigen::Matrix4d::Identity();
    for (size_t r = 0; r < m.size(); ++r) {
      if (!m[r].is_array() || m[r].size() != 4)
        fail(path, where + "transform_matrix[" + std::to_string(r) + "]", "must have 4 numbers");
      for (int c = 0; c < 4; ++c) {
        if (!m[r][c].is_number() || !std::isfinite(m[r][c].get<double>()))
          fail(path, where + "transform_matrix", "entries must be finite numbers");
        M(r, c) = m[r][c].get<double>();
      }
    }
    const Eigen::Matrix3d R = M.topLeftCorner<3, 3>();
    if ((R.transpose() * R - Eigen::Matrix3d::Identity()).norm() > 1e-4 || R.determinant() < 0)
      fail(path, where + "transform_matrix", "rotation part is not orthonormal (tolerance 1e-4)");
    Eigen::Isometry3d gl = Eigen::Isometry3d::Identity();
    gl.linear() = R;
    gl.translation() = M.topRightCorner<3, 1>();
    frame.T_base_camera = gl * glFromCv();
    d.frames.push_back(frame);
  }
  if (j.contains("ngpmpc")) d.extra = j["ngpmpc"];
  return d;
}

}  // namespace ngpmpc
