#include "ngpmpc/common/colmap_model.h"

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace ngpmpc {
namespace {

[[noreturn]] void fail(const std::filesystem::path& path, const std::string& what) {
  throw std::runtime_error(path.string() + ": " + what);
}

struct ModelInfo {
  const char* name;
  int params;
};
// COLMAP's camera model ids (src/base/camera_models.h) and their parameter counts.
constexpr ModelInfo kModels[] = {{"SIMPLE_PINHOLE", 3},
                                 {"PINHOLE", 4},
                                 {"SIMPLE_RADIAL", 4},
                                 {"RADIAL", 5},
                                 {"OPENCV", 8},
                                 {"OPENCV_FISHEYE", 8},
                                 {"FULL_OPENCV", 12},
                                 {"FOV", 5},
                                 {"SIMPLE_RADIAL_FISHEYE", 4},
                                 {"RADIAL_FISHEYE", 5},
                                 {"THIN_PRISM_FISHEYE", 12}};

int paramCount(const std::string& model) {
  for (const ModelInfo& m : kModels)
    if (model == m.name) return m.params;
  return -1;
}

// Text files: the lines that are not comments or blank.
std::vector<std::string> dataLines(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) fail(path, "cannot open");
  std::vector<std::string> lines;
  std::string line;
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const size_t first = line.find_first_not_of(" \t");
    if (first == std::string::npos || line[first] == '#') continue;
    lines.push_back(line);
  }
  return lines;
}

// Binary files: little-endian reads that name the file when it ends early.
class Reader {
 public:
  explicit Reader(const std::filesystem::path& path) : path_(path), in_(path, std::ios::binary) {
    if (!in_) fail(path, "cannot open");
  }
  template <class T>
  T get() {
    T v;
    in_.read(reinterpret_cast<char*>(&v), sizeof v);
    if (!in_) fail(path_, "ends early (truncated or not a COLMAP model)");
    return v;
  }
  std::string cString() {
    std::string s;
    for (char c; (c = get<char>()) != '\0';) {
      s.push_back(c);
      if (s.size() > 4096) fail(path_, "an image name longer than 4096 bytes");
    }
    return s;
  }
  uint64_t count(const char* what, uint64_t limit) {
    const uint64_t n = get<uint64_t>();
    if (n > limit)
      fail(path_, std::string(what) + ": " + std::to_string(n) + " is over the limit of " +
                      std::to_string(limit));
    return n;
  }

 private:
  std::filesystem::path path_;
  std::ifstream in_;
};

constexpr uint64_t kMaxImages = 1u << 20, kMaxPoints = 1u << 28, kMaxPoints2d = 1u << 24;

void readCamerasText(const std::filesystem::path& path, ColmapModel& m) {
  for (const std::string& line : dataLines(path)) {
    std::istringstream s(line);
    ColmapCamera c;
    if (!(s >> c.id >> c.model >> c.width >> c.height))
      fail(path, "camera line '" + line + "': expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS");
    for (double p; s >> p;) c.params.push_back(p);
    m.cameras[c.id] = c;
  }
}

void readCamerasBinary(const std::filesystem::path& path, ColmapModel& m) {
  Reader r(path);
  const uint64_t n = r.count("cameras", 1u << 16);
  for (uint64_t i = 0; i < n; ++i) {
    ColmapCamera c;
    c.id = r.get<uint32_t>();
    const int32_t model = r.get<int32_t>();
    if (model < 0 || model >= int32_t(std::size(kModels)))
      fail(path, "camera " + std::to_string(c.id) + ": unknown model id " + std::to_string(model));
    c.model = kModels[model].name;
    c.width = int(r.get<uint64_t>());
    c.height = int(r.get<uint64_t>());
    for (int p = 0; p < kModels[model].params; ++p) c.params.push_back(r.get<double>());
    m.cameras[c.id] = c;
  }
}

void readImagesText(const std::filesystem::path& path, ColmapModel& m) {
  // Two lines per image: the pose and name, then the 2-D points (possibly empty, so blank
  // lines count here: read every line after the header).
  std::ifstream in(path);
  if (!in) fail(path, "cannot open");
  std::string line;
  bool pose_line = true;
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (!line.empty() && line[0] == '#') continue;
    if (!pose_line) {
      pose_line = true;  // the 2-D points: not needed here
      continue;
    }
    if (line.find_first_not_of(" \t") == std::string::npos) continue;
    std::istringstream s(line);
    ColmapImage im;
    double qw, qx, qy, qz;
    if (!(s >> im.id >> qw >> qx >> qy >> qz >> im.t_cam_world.x() >> im.t_cam_world.y() >>
          im.t_cam_world.z() >> im.camera_id))
      fail(path,
           "image line '" + line + "': expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME");
    std::getline(s >> std::ws, im.name);
    if (im.name.empty()) fail(path, "image " + std::to_string(im.id) + ": NAME missing");
    im.q_cam_world = Eigen::Quaterniond(qw, qx, qy, qz);
    m.images.push_back(im);
    pose_line = false;
  }
}

void readImagesBinary(const std::filesystem::path& path, ColmapModel& m) {
  Reader r(path);
  const uint64_t n = r.count("images", kMaxImages);
  for (uint64_t i = 0; i < n; ++i) {
    ColmapImage im;
    im.id = r.get<uint32_t>();
    const double qw = r.get<double>(), qx = r.get<double>(), qy = r.get<double>(),
                 qz = r.get<double>();
    im.q_cam_world = Eigen::Quaterniond(qw, qx, qy, qz);
    for (int a = 0; a < 3; ++a) im.t_cam_world[a] = r.get<double>();
    im.camera_id = r.get<uint32_t>();
    im.name = r.cString();
    const uint64_t points = r.count("an image's 2-D points", kMaxPoints2d);
    for (uint64_t p = 0; p < points; ++p) {
      r.get<double>();
      r.get<double>();
      r.get<int64_t>();
    }
    m.images.push_back(im);
  }
}

void readPointsText(const std::filesystem::path& path, ColmapModel& m) {
  for (const std::string& line : dataLines(path)) {
    std::istringstream s(line);
    uint64_t id;
    ColmapPoint p;
    int rgb[3];
    if (!(s >> id >> p.xyz.x() >> p.xyz.y() >> p.xyz.z() >> rgb[0] >> rgb[1] >> rgb[2] >> p.error))
      fail(path, "point line '" + line.substr(0, 80) + "': expected POINT3D_ID X Y Z R G B ERROR");
    for (int a = 0; a < 3; ++a) p.rgb[size_t(a)] = uint8_t(std::clamp(rgb[a], 0, 255));
    int64_t image, index, elements = 0;
    while (s >> image >> index) ++elements;
    p.track_length = int(elements);
    m.points.push_back(p);
  }
}

void readPointsBinary(const std::filesystem::path& path, ColmapModel& m) {
  Reader r(path);
  const uint64_t n = r.count("points", kMaxPoints);
  m.points.reserve(size_t(n));
  for (uint64_t i = 0; i < n; ++i) {
    ColmapPoint p;
    r.get<uint64_t>();
    for (int a = 0; a < 3; ++a) p.xyz[a] = r.get<double>();
    for (int a = 0; a < 3; ++a) p.rgb[size_t(a)] = r.get<uint8_t>();
    p.error = r.get<double>();
    const uint64_t track = r.count("a point's track", kMaxImages);
    for (uint64_t t = 0; t < track; ++t) {
      r.get<uint32_t>();
      r.get<uint32_t>();
    }
    p.track_length = int(track);
    m.points.push_back(p);
  }
}

}  // namespace

Eigen::Isometry3d ColmapImage::cameraToWorld() const {
  Eigen::Isometry3d T_cam_world = Eigen::Isometry3d::Identity();
  T_cam_world.linear() = q_cam_world.normalized().toRotationMatrix();
  T_cam_world.translation() = t_cam_world;
  return T_cam_world.inverse();
}

ColmapModel readColmapModel(const std::filesystem::path& dir) {
  ColmapModel m;
  const bool text = std::filesystem::exists(dir / "cameras.txt");
  const bool binary = std::filesystem::exists(dir / "cameras.bin");
  if (!text && !binary)
    fail(dir,
         "not a COLMAP model (no cameras.txt or cameras.bin; a mapper writes its models in "
         "numbered folders: sparse/0, sparse/1, ...)");
  if (text) {
    readCamerasText(dir / "cameras.txt", m);
    readImagesText(dir / "images.txt", m);
    if (std::filesystem::exists(dir / "points3D.txt")) readPointsText(dir / "points3D.txt", m);
  } else {
    readCamerasBinary(dir / "cameras.bin", m);
    readImagesBinary(dir / "images.bin", m);
    if (std::filesystem::exists(dir / "points3D.bin")) readPointsBinary(dir / "points3D.bin", m);
  }
  for (const auto& [id, c] : m.cameras) {
    const int want = paramCount(c.model);
    if (want < 0) fail(dir, "camera " + std::to_string(id) + ": unknown model " + c.model);
    if (int(c.params.size()) != want)
      fail(dir, "camera " + std::to_string(id) + ": " + c.model + " has " + std::to_string(want) +
                    " parameters, the file gives " + std::to_string(c.params.size()));
  }
  for (const ColmapImage& im : m.images) {
    if (!m.cameras.count(im.camera_id))
      fail(dir, "image " + std::to_string(im.id) + " (" + im.name + "): camera " +
                    std::to_string(im.camera_id) + " is not in the cameras file");
    if (!(std::abs(im.q_cam_world.norm() - 1) < 1e-3) || !im.t_cam_world.allFinite())
      fail(dir, "image " + std::to_string(im.id) + " (" + im.name +
                    "): the pose is not a unit quaternion and a finite translation");
  }
  return m;
}

void writeColmapText(const std::filesystem::path& dir, const ColmapModel& m) {
  std::filesystem::create_directories(dir);
  std::ofstream cams(dir / "cameras.txt"), images(dir / "images.txt"), points(dir / "points3D.txt");
  cams.precision(17);
  images.precision(17);
  points.precision(17);
  cams << "# CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]\n";
  for (const auto& [id, c] : m.cameras) {
    cams << id << ' ' << c.model << ' ' << c.width << ' ' << c.height;
    for (const double p : c.params) cams << ' ' << p;
    cams << '\n';
  }
  images << "# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME\n# POINTS2D[] as (X, Y, POINT3D_ID)\n";
  for (const ColmapImage& im : m.images) {
    const Eigen::Quaterniond& q = im.q_cam_world;
    images << im.id << ' ' << q.w() << ' ' << q.x() << ' ' << q.y() << ' ' << q.z() << ' '
           << im.t_cam_world.x() << ' ' << im.t_cam_world.y() << ' ' << im.t_cam_world.z() << ' '
           << im.camera_id << ' ' << im.name << "\n\n";
  }
  points << "# POINT3D_ID X Y Z R G B ERROR TRACK[]\n";
  for (size_t n = 0; n < m.points.size(); ++n) {
    const ColmapPoint& p = m.points[n];
    points << n + 1 << ' ' << p.xyz.x() << ' ' << p.xyz.y() << ' ' << p.xyz.z() << ' '
           << int(p.rgb[0]) << ' ' << int(p.rgb[1]) << ' ' << int(p.rgb[2]) << ' ' << p.error
           << '\n';
  }
  for (std::ofstream* f : {&cams, &images, &points}) {
    f->close();
    if (!*f) fail(dir, "write failed");
  }
}

CameraIntrinsics colmapIntrinsics(const ColmapCamera& c) {
  CameraIntrinsics k;
  k.width = c.width;
  k.height = c.height;
  const std::vector<double>& p = c.params;
  const std::string where = "COLMAP camera " + std::to_string(c.id) + " (" + c.model + ")";
  if (int(p.size()) != paramCount(c.model))
    throw std::runtime_error(where + ": wrong number of parameters");
  if (c.model == "SIMPLE_PINHOLE" || c.model == "SIMPLE_RADIAL" || c.model == "RADIAL") {
    k.fx = k.fy = p[0];
    k.cx = p[1];
    k.cy = p[2];
    if (c.model != "SIMPLE_PINHOLE") k.k1 = p[3];
    if (c.model == "RADIAL") k.k2 = p[4];
  } else if (c.model == "PINHOLE" || c.model == "OPENCV" || c.model == "FULL_OPENCV") {
    k.fx = p[0];
    k.fy = p[1];
    k.cx = p[2];
    k.cy = p[3];
    if (c.model != "PINHOLE") {
      k.k1 = p[4];
      k.k2 = p[5];
      k.p1 = p[6];
      k.p2 = p[7];
    }
    if (c.model == "FULL_OPENCV") {
      k.k3 = p[8];
      if (p[9] != 0 || p[10] != 0 || p[11] != 0)
        throw std::runtime_error(where +
                                 ": k4, k5, k6 are not 0 (the rational model is not "
                                 "supported; use OPENCV)");
    }
  } else {
    throw std::runtime_error(where +
                             ": not supported yet (fisheye and FOV models); supported: "
                             "SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, "
                             "FULL_OPENCV");
  }
  if (const std::string e = k.validate(); !e.empty()) throw std::runtime_error(where + ": " + e);
  return k;
}

ScanDataset colmapToDataset(const ColmapModel& m, const std::string& image_prefix) {
  if (m.images.empty()) throw std::runtime_error("COLMAP model: no registered images");
  ScanDataset d;
  d.intrinsics = colmapIntrinsics(m.cameras.at(m.images.front().camera_id));
  for (const auto& [id, c] : m.cameras) {
    const uint32_t camera = id;  // (a structured binding is not captured before C++20's P1091)
    const bool used = std::any_of(m.images.begin(), m.images.end(),
                                  [&](const ColmapImage& im) { return im.camera_id == camera; });
    if (!used) continue;
    const CameraIntrinsics k = colmapIntrinsics(c);
    const double a[] = {k.fx, k.fy, k.cx, k.cy, k.k1, k.k2, k.k3, k.p1, k.p2};
    const double b[] = {d.intrinsics.fx, d.intrinsics.fy, d.intrinsics.cx,
                        d.intrinsics.cy, d.intrinsics.k1, d.intrinsics.k2,
                        d.intrinsics.k3, d.intrinsics.p1, d.intrinsics.p2};
    bool same = k.width == d.intrinsics.width && k.height == d.intrinsics.height;
    for (int i = 0; i < 9; ++i) same = same && std::abs(a[i] - b[i]) <= 1e-9 * (1 + std::abs(b[i]));
    if (!same)
      throw std::runtime_error(
          "COLMAP model: " + std::to_string(m.cameras.size()) +
          " cameras with different intrinsics; one camera is supported (run COLMAP with "
          "--ImageReader.single_camera 1)");
  }
  std::vector<const ColmapImage*> sorted;
  for (const ColmapImage& im : m.images) sorted.push_back(&im);
  std::sort(sorted.begin(), sorted.end(),
            [](const ColmapImage* a, const ColmapImage* b) { return a->name < b->name; });
  for (const ColmapImage* im : sorted) {
    ScanFrame f;
    f.file_path = image_prefix.empty() ? im->name : image_prefix + "/" + im->name;
    f.T_base_camera = im->cameraToWorld();
    d.frames.push_back(f);
  }
  return d;
}

Eigen::Isometry3d PoseAlignment::apply(const Eigen::Isometry3d& T) const {
  Eigen::Isometry3d out = Eigen::Isometry3d::Identity();
  out.linear() = R * T.linear();
  out.translation() = apply(Eigen::Vector3d(T.translation()));
  return out;
}

PoseAlignment fitSimilarity(const std::vector<Eigen::Vector3d>& src,
                            const std::vector<Eigen::Vector3d>& dst) {
  if (src.size() != dst.size() || src.size() < 3)
    throw std::runtime_error("alignment: " + std::to_string(std::min(src.size(), dst.size())) +
                             " point pairs; at least 3 are needed");
  // Umeyama (1991): the similarity that best maps `src` onto `dst` in least squares.
  const double n = double(src.size());
  Eigen::Vector3d mu_s = Eigen::Vector3d::Zero(), mu_d = Eigen::Vector3d::Zero();
  for (size_t i = 0; i < src.size(); ++i) {
    mu_s += src[i] / n;
    mu_d += dst[i] / n;
  }
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero(), spread = Eigen::Matrix3d::Zero();
  double var_s = 0;
  for (size_t i = 0; i < src.size(); ++i) {
    const Eigen::Vector3d s = src[i] - mu_s, d = dst[i] - mu_d;
    cov += d * s.transpose() / n;
    spread += s * s.transpose() / n;
    var_s += s.squaredNorm() / n;
  }
  // The points must span a plane at least.
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(spread);
  if (!(eig.eigenvalues()[1] > 1e-12 * std::max(eig.eigenvalues()[2], 1e-300)))
    throw std::runtime_error("alignment: the matched points are collinear");
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d S = Eigen::Matrix3d::Identity();
  if (svd.matrixU().determinant() * svd.matrixV().determinant() < 0) S(2, 2) = -1;
  PoseAlignment a;
  a.R = svd.matrixU() * S * svd.matrixV().transpose();
  a.scale = (svd.singularValues().asDiagonal() * S).trace() / var_s;
  a.t = mu_d - a.scale * a.R * mu_s;
  a.matched = int(src.size());
  return a;
}

PoseAlignment alignToReference(ScanDataset& d, const ScanDataset& reference) {
  std::map<std::string, const ScanFrame*> by_name;
  for (const ScanFrame& f : reference.frames)
    by_name[std::filesystem::path(f.file_path).filename().string()] = &f;
  std::vector<std::pair<const ScanFrame*, ScanFrame*>> pairs;
  for (ScanFrame& f : d.frames) {
    const auto it = by_name.find(std::filesystem::path(f.file_path).filename().string());
    if (it != by_name.end()) pairs.emplace_back(it->second, &f);
  }
  if (pairs.size() < 3)
    throw std::runtime_error("alignment: " + std::to_string(pairs.size()) +
                             " frames match the reference by image file name; at least 3 are "
                             "needed");
  std::vector<Eigen::Vector3d> src, dst;
  for (const auto& [ref, f] : pairs) {
    src.push_back(f->T_base_camera.translation());
    dst.push_back(ref->T_base_camera.translation());
  }
  PoseAlignment a = fitSimilarity(src, dst);
  a.matched = int(pairs.size());
  for (ScanFrame& f : d.frames) f.T_base_camera = a.apply(f.T_base_camera);
  for (const auto& [ref, f] : pairs) {
    const double e = (f->T_base_camera.translation() - ref->T_base_camera.translation()).norm();
    a.mean_position_m += e / double(pairs.size());
    a.max_position_m = std::max(a.max_position_m, e);
    const Eigen::AngleAxisd r(ref->T_base_camera.linear().transpose() * f->T_base_camera.linear());
    a.mean_rotation_deg += r.angle() * 180.0 / M_PI / double(pairs.size());
  }
  return a;
}

void writePointsPly(const std::filesystem::path& path, const std::vector<ColmapPoint>& points) {
  std::ofstream out(path, std::ios::binary);
  if (!out) fail(path, "cannot open for writing");
  out << "ply\nformat binary_little_endian 1.0\nelement vertex " << points.size()
      << "\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\n"
         "property uchar green\nproperty uchar blue\nend_header\n";
  for (const ColmapPoint& p : points) {
    const float xyz[3] = {float(p.xyz.x()), float(p.xyz.y()), float(p.xyz.z())};
    out.write(reinterpret_cast<const char*>(xyz), sizeof xyz);
    out.write(reinterpret_cast<const char*>(p.rgb.data()), 3);
  }
  out.close();
  if (!out) fail(path, "write failed");
}

std::vector<Eigen::Vector3d> readPointsPly(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) fail(path, "cannot open");
  std::string line, format;
  int64_t vertices = -1;
  bool in_vertex = false;
  struct Property {
    std::string type, name;
  };
  std::vector<Property> props;
  std::getline(in, line);
  if (line.rfind("ply", 0) != 0) fail(path, "not a PLY file");
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::istringstream s(line);
    std::string word;
    s >> word;
    if (word == "format") {
      s >> format;
    } else if (word == "element") {
      std::string name;
      int64_t n;
      s >> name >> n;
      in_vertex = name == "vertex";
      if (in_vertex)
        vertices = n;
      else if (vertices < 0)
        fail(path, "an element before 'vertex' is not supported");
    } else if (word == "property" && in_vertex) {
      Property p;
      s >> p.type;
      if (p.type == "list") fail(path, "a list property in the vertex element");
      s >> p.name;
      props.push_back(p);
    } else if (word == "end_header") {
      break;
    }
  }
  if (vertices < 0 || vertices > int64_t(kMaxPoints))
    fail(path, "element vertex: missing or over " + std::to_string(kMaxPoints));
  int axis[3] = {-1, -1, -1};
  for (size_t i = 0; i < props.size(); ++i)
    for (int a = 0; a < 3; ++a)
      if (props[i].name == std::string(1, char('x' + a))) axis[a] = int(i);
  if (axis[0] < 0 || axis[1] < 0 || axis[2] < 0) fail(path, "vertex: x, y, z properties missing");
  const auto size = [&](const std::string& t) -> int {
    if (t == "char" || t == "uchar" || t == "int8" || t == "uint8") return 1;
    if (t == "short" || t == "ushort" || t == "int16" || t == "uint16") return 2;
    if (t == "int" || t == "uint" || t == "float" || t == "int32" || t == "uint32" ||
        t == "float32")
      return 4;
    if (t == "double" || t == "float64") return 8;
    fail(path, "property type '" + t + "' unknown");
  };
  std::vector<Eigen::Vector3d> points;
  points.reserve(size_t(vertices));
  if (format == "ascii") {
    for (int64_t v = 0; v < vertices; ++v) {
      std::vector<double> values(props.size());
      for (double& x : values)
        if (!(in >> x)) fail(path, "vertex " + std::to_string(v) + ": ends early");
      points.emplace_back(values[size_t(axis[0])], values[size_t(axis[1])],
                          values[size_t(axis[2])]);
    }
    return points;
  }
  if (format != "binary_little_endian")
    fail(path, "format '" + format + "' is not supported (ascii, binary_little_endian)");
  int stride = 0;
  std::vector<int> offset;
  for (const Property& p : props) {
    offset.push_back(stride);
    stride += size(p.type);
  }
  std::vector<char> row(static_cast<size_t>(stride));
  const auto value = [&](int i) -> double {
    const std::string& t = props[size_t(i)].type;
    const char* at = row.data() + offset[size_t(i)];
    if (t == "float" || t == "float32") {
      float f;
      std::memcpy(&f, at, 4);
      return f;
    }
    if (t == "double" || t == "float64") {
      double d;
      std::memcpy(&d, at, 8);
      return d;
    }
    fail(path, "x, y, z must be float or double, not " + t);
  };
  for (int64_t v = 0; v < vertices; ++v) {
    in.read(row.data(), stride);
    if (!in) fail(path, "vertex " + std::to_string(v) + ": ends early");
    points.emplace_back(value(axis[0]), value(axis[1]), value(axis[2]));
  }
  return points;
}

}  // namespace ngpmpc
