#pragma once
// Pinhole camera with optional OpenCV (Brown-Conrady) distortion.
//
// Pixel convention: continuous pixel coordinates with the image's top-left corner at (0, 0),
// so the centre of pixel (u, v) is (u + 0.5, v + 0.5), as in COLMAP and nerfstudio.
// Camera frame: OpenCV axes (x right, y down, z forward). transforms.json stores OpenGL axes
// (x right, y up, z backward); `glFromCv` converts between the two.

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>

namespace ngpmpc {

struct CameraIntrinsics {
  /// The smallest image side validate() accepts (also the floor of a downscale).
  static constexpr int kMinSide = 8;
  int width = 640;
  int height = 480;
  double fx = 500.0, fy = 500.0;  ///< focal lengths in pixels
  double cx = 320.0, cy = 240.0;  ///< principal point, in the pixel convention above
  double k1 = 0.0, k2 = 0.0, p1 = 0.0, p2 = 0.0, k3 = 0.0;  ///< OpenCV distortion

  bool hasDistortion() const { return k1 != 0 || k2 != 0 || p1 != 0 || p2 != 0 || k3 != 0; }
  /// Empty when sane, else the field and the limit that failed.
  std::string validate() const;

  /// Intrinsics for a horizontal field of view in degrees, principal point at the centre.
  static CameraIntrinsics fromFov(int width, int height, double hfov_deg);
  /// The same camera for its image reduced by an integer factor: each output pixel averages a
  /// factor x factor block, the columns and rows past the last whole block are dropped, and the
  /// focal lengths and principal point are divided by the factor (the distortion acts on
  /// normalised coordinates and stays).
  CameraIntrinsics downscaled(int factor) const;

  /// Pixel of a point in the (OpenCV) camera frame; z must be > 0.
  Eigen::Vector2d project(const Eigen::Vector3d& p_camera) const;
  /// Normalised, undistorted image-plane point (x/z, y/z) of a pixel; inverts the distortion
  /// by fixed-point iteration (converges for the mild distortion of real lenses).
  Eigen::Vector2d undistort(const Eigen::Vector2d& pixel) const;
  /// Unit ray direction in the camera frame through a pixel.
  Eigen::Vector3d ray(const Eigen::Vector2d& pixel) const;
};

/// Right-multiplying a camera-to-base pose in OpenCV axes by this gives OpenGL axes (and back).
inline Eigen::Isometry3d glFromCv() {
  Eigen::Isometry3d flip = Eigen::Isometry3d::Identity();
  flip.linear() = Eigen::Vector3d(1, -1, -1).asDiagonal();
  return flip;
}

/// A camera pose looking from `eye_m` at `target_m` with the image's up close to `up`
/// (OpenCV axes: +z towards the target, +y down the image).
Eigen::Isometry3d lookAt(const Eigen::Vector3d& eye_m, const Eigen::Vector3d& target_m,
                         const Eigen::Vector3d& up = Eigen::Vector3d::UnitZ());

}  // namespace ngpmpc
