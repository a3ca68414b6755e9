#pragma once
// Solid shapes of the scene format, in their own object frame (base on the plane z = 0,
// centred on the z axis). Every shape gives the exact signed Euclidean distance to its surface
// (negative inside) and a triangle mesh for rendering.

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "ngpmpc/common/triangle_mesh.h"

namespace ngpmpc::sim {

using TriangleMesh = ::ngpmpc::TriangleMesh;

class Shape {
 public:
  virtual ~Shape() = default;
  virtual std::string type() const = 0;

  /// Exact signed distance (metres, negative inside) from `p` in the object frame.
  /// With `open_base`, the base face (the shape's surface on the plane z = 0, where the shape
  /// stands on the table) does not count as surface for points inside the shape: the shape and
  /// the table then form one solid, and the depth inside is measured to the remaining surface.
  /// `bound` lets a caller that only needs values below it save work: outside the shape, a
  /// result >= bound may stand for any true distance >= bound (analytic shapes ignore it).
  virtual double signedDistance(const Eigen::Vector3d& p, bool open_base = false,
                                double bound = std::numeric_limits<double>::infinity()) const = 0;

  /// Axis-aligned bounds of the solid in the object frame.
  virtual Eigen::AlignedBox3d bounds() const = 0;

  /// A triangle mesh of the surface for rendering; `segments` is the number of facets around a
  /// full circle. The facets' chord error is at most r * (1 - cos(pi / segments)).
  virtual TriangleMesh tessellate(int segments) const = 0;
};

using ShapePtr = std::shared_ptr<const Shape>;

}  // namespace ngpmpc::sim
