#include "ngpmpc/sim/renderer.h"

#include <tbb/parallel_for.h>

#include <cmath>
#include <limits>

#include "ngpmpc/common/embree_device.h"
#include "ngpmpc/robot/hand_eye.h"
#include "ngpmpc/sim/shapes.h"

namespace ngpmpc::sim {
namespace {

using Eigen::Vector3d;

// The room around the table: a floor below the table and four walls, far enough that the
// arm's views over the workspace see them only as background.
constexpr double kFloorBelowTableM = 0.76;
constexpr double kRoomHalfExtentM = 2.0;
constexpr double kRoomHeightM = 2.6;

TriangleMesh quad(const Eigen::Vector3f& a, const Eigen::Vector3f& b, const Eigen::Vector3f& c,
                  const Eigen::Vector3f& d) {
  TriangleMesh m;
  m.addTriangle(a, b, c);
  m.addTriangle(a, c, d);
  return m;
}

// A hash of a point and a counter, as a number in [0, 1): the shadow and occlusion rays of a
// shading point are fixed by where it is, so renders do not depend on the thread count.
double hashUnit(const Vector3d& p, uint32_t k) {
  uint64_t h = 0x9E3779B97F4A7C15ull ^ k;
  for (int a = 0; a < 3; ++a) {
    h ^= uint64_t(int64_t(std::llround(p[a] * 1e7))) + 0x9E3779B97F4A7C15ull + (h << 6) + (h >> 2);
    h *= 0xBF58476D1CE4E5B9ull;
    h ^= h >> 31;
  }
  return double(h >> 11) / double(uint64_t(1) << 53);
}

// Two unit vectors perpendicular to n and to each other.
void basis(const Vector3d& n, Vector3d* a, Vector3d* b) {
  *a = (std::abs(n.x()) < 0.9 ? Vector3d::UnitX() : Vector3d::UnitY()).cross(n).normalized();
  *b = n.cross(*a);
}

}  // namespace

bool Renderer::occluded(const Vector3d& origin, const Vector3d& direction, float tfar) const {
  RTCIntersectContext context;
  rtcInitIntersectContext(&context);
  RTCRay ray = embreeRay(origin.cast<float>(), direction.cast<float>(), 1e-5f, tfar).ray;
  rtcOccluded1(scene_, &context, &ray);
  return ray.tfar < 0;
}

Renderer::Renderer(const Scene& scene, const RenderOptions& options)
    : options_(options), light_dir_(options.light_direction.normalized()) {
  scene_ = rtcNewScene(embreeDevice());
  rtcSetSceneFlags(scene_, RTC_SCENE_FLAG_ROBUST);
  // Table.
  const Eigen::AlignedBox3d tb = scene.table.box();
  Eigen::Isometry3d T_table = Eigen::Isometry3d::Identity();
  T_table.translation() = Vector3d(tb.center().x(), tb.center().y(), tb.min().z());
  addSurface(BoxShape(tb.sizes()).tessellate(4), T_table, -1, scene.table.material);
  // Objects.
  for (size_t i = 0; i < scene.objects.size(); ++i) {
    const SceneObject& o = scene.objects[i];
    addSurface(o.shape->tessellate(options.segments), o.T_base_object, int(i), o.material);
  }
  // Room.
  if (scene.walls) {
    const float zf = float(scene.table.top_z - kFloorBelowTableM);
    const float zc = zf + float(kRoomHeightM);
    const float cx = float(scene.table.center.x()), cy = float(scene.table.center.y());
    const float h = float(kRoomHalfExtentM);
    using V = Eigen::Vector3f;
    const V p00(cx - h, cy - h, zf), p10(cx + h, cy - h, zf), p11(cx + h, cy + h, zf),
        p01(cx - h, cy + h, zf);
    const V up(0, 0, zc - zf);
    const uint32_t s = scene.environment_seed;
    Material floor{TextureKind::kChecker, {0.45, 0.45, 0.42}, {0.3, 0.3, 0.28}, s};
    addSurface(quad(p00, p10, p11, p01), Eigen::Isometry3d::Identity(), -2, floor, 0.1);
    const V corners[4] = {p00, p10, p11, p01};
    for (int w = 0; w < 4; ++w) {
      const V a = corners[w], b = corners[(w + 1) % 4];
      Material wall{w % 2 ? TextureKind::kNoise : TextureKind::kStripes,
                    Vector3d(0.55 + 0.1 * w, 0.6 - 0.05 * w, 0.5 + 0.07 * (3 - w)),
                    Vector3d(0.25, 0.3 - 0.03 * w, 0.35), s + uint32_t(w) + 1};
      // Room textures are evaluated at a coarser scale so that their detail reads at distance.
      addSurface(quad(a, b, b + up, a + up), Eigen::Isometry3d::Identity(), -2, wall, 0.1);
    }
    background_ = Vector3d(0.8, 0.82, 0.85);
  } else {
    background_ = Vector3d(0.05, 0.05, 0.06);
  }
  rtcCommitScene(scene_);
  checkEmbree("Renderer scene build");
}

Renderer::~Renderer() {
  if (scene_) rtcReleaseScene(scene_);
}

void Renderer::addSurface(const TriangleMesh& mesh, const Eigen::Isometry3d& T_base_local,
                          int object, const Material& material, double texture_scale) {
  RTCGeometry geom = rtcNewGeometry(embreeDevice(), RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* vb = static_cast<float*>(rtcSetNewGeometryBuffer(
      geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), mesh.vertices.size()));
  auto* ib = static_cast<unsigned*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0,
                                                            RTC_FORMAT_UINT3, 3 * sizeof(unsigned),
                                                            mesh.triangles.size()));
  for (size_t v = 0; v < mesh.vertices.size(); ++v) {
    const Vector3d p = T_base_local * mesh.vertices[v].cast<double>();
    for (int a = 0; a < 3; ++a) vb[3 * v + a] = float(p[a]);
  }
  for (size_t t = 0; t < mesh.triangles.size(); ++t)
    for (int a = 0; a < 3; ++a) ib[3 * t + a] = unsigned(mesh.triangles[t][a]);
  rtcCommitGeometry(geom);
  const unsigned id = rtcAttachGeometry(scene_, geom);
  rtcReleaseGeometry(geom);
  if (id != surfaces_.size()) throw std::logic_error("Embree geometry ids must be dense");
  Surface s{object, material, T_base_local.inverse(), texture_scale, nullptr};
  if (material.texture == TextureKind::kCharuco) {
    robot::CharucoBoardSpec spec;
    spec.squares_x = material.board_squares_x;
    spec.squares_y = material.board_squares_y;
    spec.square_m = material.board_square_m;
    spec.marker_m = material.board_marker_m;
    spec.dictionary = material.board_dictionary;
    auto board = std::make_shared<BoardImage>();
    // 64 pixels a square: finer than any camera here sees it.
    board->grey = robot::charucoBoardImage(spec, 64, &board->pixels_from_board);
    board->width_m = spec.squares_x * spec.square_m;
    board->height_m = spec.squares_y * spec.square_m;
    s.board = board;
  }
  surfaces_.push_back(s);
  triangles_ += mesh.triangles.size();
}

RayHit Renderer::castWithGeom(const Vector3d& origin, const Vector3d& direction,
                              unsigned* geom) const {
  const Vector3d d = direction.normalized();
  RTCIntersectContext context;
  rtcInitIntersectContext(&context);
  RTCRayHit rh =
      embreeRay(origin.cast<float>(), d.cast<float>(), 0.f, std::numeric_limits<float>::infinity());
  rtcIntersect1(scene_, &context, &rh);
  RayHit hit;
  *geom = rh.hit.geomID;
  if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return hit;
  hit.hit = true;
  hit.distance_m = rh.ray.tfar;
  hit.object = surfaces_[rh.hit.geomID].object;
  hit.point = origin + hit.distance_m * d;
  Vector3d n(rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z);
  n.normalize();
  if (n.dot(d) > 0) n = -n;
  hit.normal = n;
  return hit;
}

RayHit Renderer::cast(const Vector3d& origin, const Vector3d& direction) const {
  unsigned geom;
  return castWithGeom(origin, direction, &geom);
}

Vector3d Renderer::shade(const RayHit& hit, unsigned geom, const Vector3d& view_dir,
                         uint32_t sample_seed) const {
  if (!hit.hit) return background_;
  const Surface& s = surfaces_[geom];
  Vector3d rho;
  if (s.board) {
    // The board on the local +z face, centred: board x along local x, the page's down along -y.
    const Vector3d p = s.T_local_base * hit.point;
    const cv::Vec3d b(p.x() + 0.5 * s.board->width_m, 0.5 * s.board->height_m - p.y(), 1.0);
    const cv::Vec3d q = s.board->pixels_from_board * b;
    const int u = int(std::floor(q[0] / q[2])), v = int(std::floor(q[1] / q[2]));
    const cv::Mat& g = s.board->grey;
    const double white =
        u >= 0 && v >= 0 && u < g.cols && v < g.rows ? g.at<uint8_t>(v, u) / 255.0 : 1.0;
    rho = Vector3d::Constant(0.03 + 0.82 * white);
  } else {
    rho = albedo(s.material, s.texture_scale * (s.T_local_base * hit.point));
  }
  double direct = std::max(0.0, hit.normal.dot(light_dir_));
  const Vector3d o = hit.point + 2e-5 * hit.normal;
  const uint32_t seed = sample_seed * 977u;
  if (direct > 0 && options_.shadows) {
    if (options_.light_radius_deg <= 0 || options_.shadow_samples <= 1) {
      if (occluded(o, light_dir_, std::numeric_limits<float>::infinity())) direct = 0;
    } else {
      // An area light: the share of rays to points of its disc that reach it.
      Vector3d a, b;
      basis(light_dir_, &a, &b);
      const double radius = std::tan(options_.light_radius_deg * M_PI / 180);
      int lit = 0;
      for (int k = 0; k < options_.shadow_samples; ++k) {
        const double r = radius * std::sqrt(hashUnit(hit.point, seed + 2 * k)),
                     phi = 2 * M_PI * hashUnit(hit.point, seed + 2 * k + 1);
        const Vector3d d =
            (light_dir_ + r * std::cos(phi) * a + r * std::sin(phi) * b).normalized();
        lit += !occluded(o, d, std::numeric_limits<float>::infinity());
      }
      direct *= double(lit) / options_.shadow_samples;
    }
  }
  // Ambient from a bright sky above and a dimmer room below.
  double ambient = options_.ambient * (0.7 + 0.3 * hit.normal.z());
  if (options_.ao_samples > 0 && s.object != -2) {
    // Cosine-weighted rays over the hemisphere: the share that escapes within ao_distance.
    Vector3d a, b;
    basis(hit.normal, &a, &b);
    int open = 0;
    for (int k = 0; k < options_.ao_samples; ++k) {
      const double u = hashUnit(hit.point, seed + 100 + 2 * k),
                   phi = 2 * M_PI * hashUnit(hit.point, seed + 101 + 2 * k);
      const double r = std::sqrt(u);
      const Vector3d d = r * std::cos(phi) * a + r * std::sin(phi) * b +
                         std::sqrt(std::max(0.0, 1 - u)) * hit.normal;
      open += !occluded(o, d, float(options_.ao_distance_m));
    }
    ambient *= double(open) / options_.ao_samples;
  }
  Vector3d colour = rho * (ambient + options_.light_intensity * direct);
  const double specular =
      s.object >= 0 ? std::max(s.material.specular, options_.specular_floor) : s.material.specular;
  if (specular > 0 && direct > 0) {
    // A white highlight about the half vector: moves with the viewpoint, unlike the albedo.
    const Vector3d half = (light_dir_ - view_dir).normalized();
    const double lobe = std::pow(std::max(0.0, hit.normal.dot(half)), options_.shininess);
    colour += Vector3d::Constant(specular * options_.light_intensity * lobe);
  }
  return colour;
}

RenderedView Renderer::render(const CameraIntrinsics& camera, const Eigen::Isometry3d& T,
                              uint32_t sample_seed) const {
  RenderedView view;
  view.rgb.create(camera.height, camera.width, CV_32FC3);
  view.depth_m.create(camera.height, camera.width, CV_32F);
  view.object_id.create(camera.height, camera.width, CV_32S);
  const int n = std::max(1, int(std::lround(std::sqrt(double(options_.samples_per_pixel)))));
  const Vector3d origin = T.translation();
  const Vector3d axis = T.linear().col(2);
  tbb::parallel_for(
      tbb::blocked_range<int>(0, camera.height), [&](const tbb::blocked_range<int>& r) {
        for (int v = r.begin(); v < r.end(); ++v) {
          auto* rgb = view.rgb.ptr<cv::Vec3f>(v);
          auto* depth = view.depth_m.ptr<float>(v);
          auto* id = view.object_id.ptr<int>(v);
          for (int u = 0; u < camera.width; ++u) {
            unsigned geom;
            const Vector3d d_centre = T.linear() * camera.ray({u + 0.5, v + 0.5});
            const RayHit centre = castWithGeom(origin, d_centre, &geom);
            depth[u] = centre.hit ? float(centre.distance_m * d_centre.dot(axis)) : 0.f;
            id[u] = centre.object;
            Vector3d colour = Vector3d::Zero();
            if (n == 1) {
              colour = shade(centre, geom, d_centre.normalized(), sample_seed);
            } else {
              for (int a = 0; a < n; ++a)
                for (int b = 0; b < n; ++b) {
                  const Eigen::Vector2d px(u + (a + 0.5) / n, v + (b + 0.5) / n);
                  const Vector3d d = T.linear() * camera.ray(px);
                  const RayHit h = castWithGeom(origin, d, &geom);
                  colour += shade(h, geom, d.normalized(), sample_seed);
                }
              colour /= double(n * n);
            }
            rgb[u] = cv::Vec3f(float(colour.x()), float(colour.y()), float(colour.z()));
          }
        }
      });
  return view;
}

}  // namespace ngpmpc::sim
