#pragma once
// A triangle mesh in an Embree BVH: exact closest-point distances (rtcPointQuery) and ray casts
// (rtcIntersect1). Used by the reconstruction (distance to the extracted mesh, visibility) and
// the ground truth (distance to object meshes).

#include <embree3/rtcore.h>

#include <Eigen/Core>
#include <limits>
#include <vector>

namespace ngpmpc {

/// Closest point on triangle (a, b, c) to p (Ericson, Real-Time Collision Detection, 5.1.5).
Eigen::Vector3d closestPointOnTriangle(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                       const Eigen::Vector3d& b, const Eigen::Vector3d& c);

class MeshIndex {
 public:
  MeshIndex(const std::vector<Eigen::Vector3f>& vertices,
            const std::vector<Eigen::Vector3i>& triangles);
  ~MeshIndex();
  MeshIndex(const MeshIndex&) = delete;
  MeshIndex& operator=(const MeshIndex&) = delete;

  /// Euclidean distance from p to the nearest triangle, or max_m if none is closer; thread-safe.
  double distance(const Eigen::Vector3d& p,
                  double max_m = std::numeric_limits<double>::infinity()) const;
  /// As distance(), and also the closest point and its triangle (-1 if none within max_m).
  /// Triangles t with skip[t] != 0 are left out when `skip` is given.
  double closest(const Eigen::Vector3d& p, double max_m, Eigen::Vector3d* point, int* triangle,
                 const char* skip = nullptr) const;
  /// Unnormalised normal (v1 - v0) x (v2 - v0) of a triangle.
  Eigen::Vector3d normal(int triangle) const {
    return (v1_[triangle] - v0_[triangle]).cross(v2_[triangle] - v0_[triangle]);
  }
  /// Distance along the ray (unit direction) to the first hit in [t_near, t_far], or +inf.
  float intersect(const Eigen::Vector3f& origin, const Eigen::Vector3f& direction, float t_near,
                  float t_far) const;
  size_t triangleCount() const { return v0_.size(); }

 private:
  struct Query;
  static bool callback(RTCPointQueryFunctionArguments* args);
  std::vector<Eigen::Vector3d> v0_, v1_, v2_;
  RTCScene scene_ = nullptr;
};

}  // namespace ngpmpc
