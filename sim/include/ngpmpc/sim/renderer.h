#pragma once
// Ray-traced images of a scene with Embree: Lambertian shading under a key light with hard
// shadows plus ambient light, a Blinn-Phong highlight on materials with `specular` > 0, procedural
// solid textures, the room when the scene asks for it, and a pinhole camera with optional OpenCV
// distortion. Thread-safe: one Renderer may render many views concurrently; each view is itself
// parallel over rows.

#include <embree3/rtcore.h>

#include <Eigen/Geometry>
#include <memory>
#include <opencv2/core.hpp>
#include <vector>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/sim/scene.h"

namespace ngpmpc::sim {

struct RenderOptions {
  int samples_per_pixel = 4;  ///< a square number: stratified n x n samples for colour
  bool shadows = true;
  int segments = 256;  ///< tessellation of curved shapes (facets per full circle)
  Eigen::Vector3d light_direction{-0.35, 0.25, 1.0};  ///< towards the key light (base frame)
  double light_intensity = 0.85;
  double ambient = 0.3;
  double shininess = 60.0;  ///< Blinn-Phong exponent of the highlight on specular materials
  // The hard profile's lighting (docs/RENDER_PROFILES.md); the defaults leave it off.
  double light_radius_deg = 0.0;  ///< angular radius of the key light: > 0 softens shadows
  int shadow_samples = 1;         ///< shadow rays per shading point towards the light's disc
  int ao_samples = 0;             ///< ambient-occlusion rays per shading point (0: none)
  double ao_distance_m = 0.05;    ///< occluders nearer than this darken the ambient term
  double specular_floor = 0.0;    ///< least specular strength of every object (not the room)
};

struct RenderedView {
  cv::Mat rgb;      ///< CV_32FC3, linear RGB in [0, 1], channel order R, G, B
  cv::Mat depth_m;  ///< CV_32F, z-depth along the optical axis of the pixel-centre ray; 0 = miss
  cv::Mat
      object_id;  ///< CV_32S, scene object index at the pixel centre; -1 table, -2 room, -3 none
};

struct RayHit {
  bool hit = false;
  double distance_m = 0;  ///< along the unit ray
  int object = -3;        ///< as in RenderedView::object_id
  Eigen::Vector3d point = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();  ///< unit, facing the ray's origin
};

class Renderer {
 public:
  explicit Renderer(const Scene& scene, const RenderOptions& options = {});
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  /// Renders one view. `T_base_camera` maps camera (OpenCV axes) into the base frame.
  /// `sample_seed` varies the soft-shadow and occlusion rays between renders.
  RenderedView render(const CameraIntrinsics& camera, const Eigen::Isometry3d& T_base_camera,
                      uint32_t sample_seed = 0) const;
  /// Casts one ray (base frame, `direction` need not be unit).
  RayHit cast(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction) const;
  /// Number of triangles in the ray-tracing scene.
  size_t triangleCount() const { return triangles_; }

 private:
  /// A ChArUco board's image and the homography from board metres to its pixels.
  struct BoardImage {
    cv::Mat grey;
    cv::Matx33d pixels_from_board;
    double width_m, height_m;  // the board's squares (without the white around them)
  };
  struct Surface {
    int object;
    Material material;
    Eigen::Isometry3d T_local_base;           // texture frame
    double texture_scale;                     // texture coordinates = scale * local point
    std::shared_ptr<const BoardImage> board;  // TextureKind::kCharuco
  };
  void addSurface(const TriangleMesh& mesh_local, const Eigen::Isometry3d& T_base_local, int object,
                  const Material& material, double texture_scale = 1.0);
  /// Radiance towards the viewer along unit `view_dir` (from the camera to the hit).
  Eigen::Vector3d shade(const RayHit& hit, unsigned geom, const Eigen::Vector3d& view_dir,
                        uint32_t sample_seed) const;
  /// Whether anything lies along the ray within `tfar`.
  bool occluded(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction, float tfar) const;
  RayHit castWithGeom(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction,
                      unsigned* geom) const;

  RenderOptions options_;
  Eigen::Vector3d light_dir_;
  Eigen::Vector3d background_;
  std::vector<Surface> surfaces_;
  RTCScene scene_ = nullptr;
  size_t triangles_ = 0;
};

}  // namespace ngpmpc::sim
