#include "ngpmpc/common/camera.h"

#include <cmath>
#include <sstream>

namespace ngpmpc {

std::string CameraIntrinsics::validate() const {
  std::ostringstream err;
  if (width < kMinSide || width > 8192)
    err << "w must be in [" << kMinSide << ", 8192] (got " << width << ")";
  else if (height < kMinSide || height > 8192)
    err << "h must be in [" << kMinSide << ", 8192] (got " << height << ")";
  else if (!(fx > 0) || !(fy > 0) || !std::isfinite(fx) || !std::isfinite(fy))
    err << "fl_x and fl_y must be finite and > 0 (got " << fx << ", " << fy << ")";
  else if (!(cx >= 0 && cx <= width) || !(cy >= 0 && cy <= height))
    err << "cx, cy must lie inside the image (got " << cx << ", " << cy << ")";
  else if (!std::isfinite(k1) || !std::isfinite(k2) || !std::isfinite(p1) || !std::isfinite(p2) ||
           !std::isfinite(k3) || std::abs(k1) > 2 || std::abs(k2) > 2 || std::abs(k3) > 2 ||
           std::abs(p1) > 0.5 || std::abs(p2) > 0.5)
    err << "distortion k1, k2, k3 must be within +-2 and p1, p2 within +-0.5";
  return err.str();
}

CameraIntrinsics CameraIntrinsics::fromFov(int width, int height, double hfov_deg) {
  CameraIntrinsics k;
  k.width = width;
  k.height = height;
  k.fx = k.fy = 0.5 * width / std::tan(0.5 * hfov_deg * M_PI / 180.0);
  k.cx = 0.5 * width;
  k.cy = 0.5 * height;
  return k;
}

CameraIntrinsics CameraIntrinsics::downscaled(int factor) const {
  CameraIntrinsics k = *this;
  k.width = width / factor;
  k.height = height / factor;
  // The pixel convention puts (0, 0) at the image's corner, so a block average is an exact
  // scaling by 1 / factor with no half-pixel shift.
  k.fx /= factor;
  k.fy /= factor;
  k.cx /= factor;
  k.cy /= factor;
  return k;
}

Eigen::Vector2d CameraIntrinsics::project(const Eigen::Vector3d& p) const {
  const double x = p.x() / p.z(), y = p.y() / p.z();
  double xd = x, yd = y;
  if (hasDistortion()) {
    const double r2 = x * x + y * y;
    const double radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x);
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y;
  }
  return {fx * xd + cx, fy * yd + cy};
}

Eigen::Vector2d CameraIntrinsics::undistort(const Eigen::Vector2d& pixel) const {
  const double xd = (pixel.x() - cx) / fx, yd = (pixel.y() - cy) / fy;
  if (!hasDistortion()) return {xd, yd};
  double x = xd, y = yd;
  for (int it = 0; it < 50; ++it) {
    const double r2 = x * x + y * y;
    const double radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
    const double dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x);
    const double dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y;
    const double nx = (xd - dx) / radial, ny = (yd - dy) / radial;
    const bool done = std::abs(nx - x) < 1e-12 && std::abs(ny - y) < 1e-12;
    x = nx;
    y = ny;
    if (done) break;
  }
  return {x, y};
}

Eigen::Vector3d CameraIntrinsics::ray(const Eigen::Vector2d& pixel) const {
  const Eigen::Vector2d n = undistort(pixel);
  return Eigen::Vector3d(n.x(), n.y(), 1.0).normalized();
}

Eigen::Isometry3d lookAt(const Eigen::Vector3d& eye, const Eigen::Vector3d& target,
                         const Eigen::Vector3d& up) {
  const Eigen::Vector3d z = (target - eye).normalized();
  Eigen::Vector3d x = z.cross(up);
  if (x.norm() < 1e-9) x = z.cross(Eigen::Vector3d::UnitX());
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear().col(0) = x;
  T.linear().col(1) = y;
  T.linear().col(2) = z;
  T.translation() = eye;
  return T;
}

}  // namespace ngpmpc
