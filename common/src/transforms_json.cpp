#include "ngpmpc/common/transforms_json.h"

#include <cmath>
#include <fstream>
#include <stdexcept>

#include "ngpmpc/common/image_header.h"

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

std::optional<std::filesystem::path> frameImagePath(const std::filesystem::path& dir,
                                                    const std::string& file_path) {
  const std::filesystem::path path = dir / file_path;
  if (std::filesystem::is_regular_file(path)) return path;
  if (!path.has_extension())
    for (const char* ext : {".png", ".jpg", ".jpeg"}) {
      std::filesystem::path p = path;
      p += ext;
      if (std::filesystem::is_regular_file(p)) return p;
    }
  return std::nullopt;
}

namespace {

// One frame's intrinsics: its own keys where it has them, else the file's (`global`, null for
// the file itself), as nerfstudio reads them. w and h stay 0 when neither has them.
struct FrameCamera {
  CameraIntrinsics k;
  double angle_x = 0, angle_y = 0;  ///< fields of view (radians) standing for fl_x, fl_y
};
FrameCamera intrinsicsOf(const std::filesystem::path& path, const json& j, const json* global,
                         const std::string& where) {
  const auto has = [&](const char* key) {
    return j.contains(key) || (global && global->contains(key));
  };
  const auto get = [&](const char* key, double fallback) {
    if (j.contains(key)) return number(path, j, key, where);
    if (global && global->contains(key)) return number(path, *global, key, "");
    return fallback;
  };
  FrameCamera c;
  CameraIntrinsics& k = c.k;
  const double w = get("w", 0), h = get("h", 0);
  if (!(w >= 0 && w <= 1e5 && h >= 0 && h <= 1e5)) fail(path, where + "w, h", "out of range");
  k.width = int(w);
  k.height = int(h);
  // instant-ngp's synthetic scenes give the fields of view (radians) instead: focal lengths
  // once the size is known (completeIntrinsics).
  if (has("fl_x"))
    k.fx = get("fl_x", 0);
  else if (has("camera_angle_x"))
    c.angle_x = get("camera_angle_x", 0);
  else
    fail(path, where + "fl_x", "missing (and no camera_angle_x)");
  if (c.angle_x != 0 && !(c.angle_x > 0 && c.angle_x < 3.1))
    fail(path, "camera_angle_x", "must be in (0, 3.1) radians");
  k.fy = has("fl_y") ? get("fl_y", 0) : 0;
  if (!has("fl_y") && has("camera_angle_y")) c.angle_y = get("camera_angle_y", 0);
  if (c.angle_y != 0 && !(c.angle_y > 0 && c.angle_y < 3.1))
    fail(path, "camera_angle_y", "must be in (0, 3.1) radians");
  k.cx = get("cx", -1);
  k.cy = get("cy", -1);
  k.k1 = get("k1", 0);
  k.k2 = get("k2", 0);
  k.k3 = get("k3", 0);
  k.p1 = get("p1", 0);
  k.p2 = get("p2", 0);
  return c;
}

// Focal lengths from fields of view, the principal point at the centre where not given, once
// the size is known.
CameraIntrinsics completeIntrinsics(const FrameCamera& c) {
  CameraIntrinsics k = c.k;
  if (c.angle_x > 0) k.fx = 0.5 * k.width / std::tan(0.5 * c.angle_x);
  if (c.angle_y > 0) k.fy = 0.5 * k.height / std::tan(0.5 * c.angle_y);
  if (k.fy == 0) k.fy = k.fx;
  if (k.cx < 0) k.cx = 0.5 * k.width;
  if (k.cy < 0) k.cy = 0.5 * k.height;
  return k;
}

bool sameCamera(const CameraIntrinsics& a, const CameraIntrinsics& b, std::string* field) {
  const auto near = [](double x, double y) {
    return std::abs(x - y) <= 1e-6 * std::max({1.0, std::abs(x), std::abs(y)});
  };
  const std::pair<const char*, std::pair<double, double>> fields[] = {
      {"w", {a.width, b.width}}, {"h", {a.height, b.height}}, {"fl_x", {a.fx, b.fx}},
      {"fl_y", {a.fy, b.fy}},    {"cx", {a.cx, b.cx}},        {"cy", {a.cy, b.cy}},
      {"k1", {a.k1, b.k1}},      {"k2", {a.k2, b.k2}},        {"k3", {a.k3, b.k3}},
      {"p1", {a.p1, b.p1}},      {"p2", {a.p2, b.p2}}};
  for (const auto& [name, v] : fields)
    if (!near(v.first, v.second)) {
      *field = std::string(name) + " " + std::to_string(v.second) + " where frames[0] has " +
               std::to_string(v.first);
      return false;
    }
  return true;
}

Eigen::Matrix4d matrixOf(const std::filesystem::path& path, const json& m,
                         const std::string& where) {
  if (!m.is_array() || (m.size() != 4 && m.size() != 3))
    fail(path, where, "must be a 4x4 (or 3x4) array");
  Eigen::Matrix4d M = Eigen::Matrix4d::Identity();
  for (size_t r = 0; r < m.size(); ++r) {
    if (!m[r].is_array() || m[r].size() != 4)
      fail(path, where + "[" + std::to_string(r) + "]", "must have 4 numbers");
    for (int c = 0; c < 4; ++c) {
      if (!m[r][c].is_number() || !std::isfinite(m[r][c].get<double>()))
        fail(path, where, "entries must be finite numbers");
      M(r, c) = m[r][c].get<double>();
    }
  }
  return M;
}

}  // namespace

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
    const std::string name = m.is_string() ? m.get<std::string>() : m.dump();
    if (name.find("FISHEYE") != std::string::npos || name == "EQUIRECTANGULAR" || name == "FOV" ||
        name == "THIN_PRISM_FISHEYE")
      fail(path, "camera_model",
           "\"" + name +
               "\" is not supported yet (fisheye and equirectangular models); "
               "supported: OPENCV, PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL");
    if (!m.is_string() || (name != "OPENCV" && name != "PINHOLE" && name != "SIMPLE_PINHOLE" &&
                           name != "SIMPLE_RADIAL" && name != "RADIAL"))
      fail(path, "camera_model",
           "unsupported camera model " + m.dump() +
               " (supported: OPENCV, PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL)");
  }
  if (!j.contains("frames") || !j["frames"].is_array() || j["frames"].empty())
    fail(path, "frames", "must be a non-empty array");
  const json& frames = j["frames"];
  // The camera: global keys, or every frame's own (which must then agree: one camera).
  const bool per_frame =
      frames[0].is_object() && (frames[0].contains("fl_x") || frames[0].contains("w") ||
                                frames[0].contains("camera_angle_x"));
  FrameCamera first = per_frame ? intrinsicsOf(path, frames[0], &j, "frames[0].")
                                : intrinsicsOf(path, j, nullptr, "");
  if (first.k.width == 0 || first.k.height == 0) {
    // instant-ngp reads the size from the images: the first one that exists.
    const std::filesystem::path dir = path.parent_path();
    for (const json& f : frames) {
      if (!f.is_object() || !f.contains("file_path") || !f["file_path"].is_string()) continue;
      const auto image = frameImagePath(dir, f["file_path"].get<std::string>());
      if (!image) continue;
      const std::optional<ImageSize> size = imageFileSize(*image);
      if (!size) fail(path, "w, h", "missing, and " + image->string() + " is not a PNG or JPEG");
      first.k.width = size->width;
      first.k.height = size->height;
      break;
    }
    if (first.k.width == 0)
      fail(path, "w, h", "missing, and no frame's image exists to read them from");
  }
  CameraIntrinsics& k = d.intrinsics;
  k = completeIntrinsics(first);
  if (const std::string err = k.validate(); !err.empty()) fail(path, "intrinsics", err);
  const double depth_default = 0.001;
  d.integer_depth_scale = number(path, j, "integer_depth_scale", "", &depth_default);
  for (size_t n = 0; n < j["frames"].size(); ++n) {
    const json& f = j["frames"][n];
    const std::string where = "frames[" + std::to_string(n) + "].";
    if (!f.is_object() || !f.contains("file_path") || !f["file_path"].is_string())
      fail(path, where + "file_path", "missing or not a string");
    ScanFrame frame;
    frame.file_path = f["file_path"].get<std::string>();
    if (f.contains("depth_file_path") && f["depth_file_path"].is_string())
      frame.depth_file_path = f["depth_file_path"].get<std::string>();
    if (per_frame && n > 0) {
      FrameCamera own = intrinsicsOf(path, f, &j, where);
      if (own.k.width == 0) own.k.width = k.width;
      if (own.k.height == 0) own.k.height = k.height;
      const CameraIntrinsics fk = completeIntrinsics(own);
      std::string field;
      if (!sameCamera(k, fk, &field))
        fail(path, where + field,
             "per-frame intrinsics must be the same for every frame (one camera)");
    }
    const Eigen::Matrix4d M =
        matrixOf(path, f.value("transform_matrix", json()), where + "transform_matrix");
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
  if (j.contains("aabb_scale")) {
    const double one = 1, third = 0.33;
    const double aabb = number(path, j, "aabb_scale", "", &one);
    const double scale = number(path, j, "scale", "", &third);
    if (!(aabb > 0 && aabb <= 1024)) fail(path, "aabb_scale", "must be in (0, 1024]");
    if (!(std::abs(scale) > 1e-9)) fail(path, "scale", "must not be 0");
    Eigen::Vector3d offset = Eigen::Vector3d::Constant(0.5);
    if (j.contains("offset")) {
      const json& o = j["offset"];
      if (!o.is_array() || o.size() != 3 || !o[0].is_number() || !o[1].is_number() ||
          !o[2].is_number())
        fail(path, "offset", "must be 3 numbers");
      for (int a = 0; a < 3; ++a) offset[a] = o[a].get<double>();
    }
    // ngp = (y, z, x) * scale + offset, so x = (ngp_z - offset_z) / scale, and so on.
    const double lo = 0.5 - 0.5 * aabb, hi = 0.5 + 0.5 * aabb;
    Eigen::Vector3d a, b;
    for (int axis = 0; axis < 3; ++axis) {
      const int ngp_axis = (axis + 2) % 3;
      a[axis] = (lo - offset[ngp_axis]) / scale;
      b[axis] = (hi - offset[ngp_axis]) / scale;
    }
    d.ngp_box = Eigen::AlignedBox3d(a.cwiseMin(b), a.cwiseMax(b));
  }
  if (j.contains("applied_transform")) {
    const Eigen::Matrix4d A = matrixOf(path, j["applied_transform"], "applied_transform");
    d.applied_transform.matrix() = A;
    d.has_applied_transform = true;
  }
  if (j.contains("ply_file_path") && j["ply_file_path"].is_string())
    d.ply_file_path = j["ply_file_path"].get<std::string>();
  return d;
}

}  // namespace ngpmpc
