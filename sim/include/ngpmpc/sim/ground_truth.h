#pragma once
// Exact ground-truth signed distance of a scene: the Euclidean distance to the surface of the
// union of the table and every object, negative inside (spec/scene-format.md, "Ground truth").

#include <Eigen/Core>

#include "ngpmpc/common/dense_grid.h"
#include "ngpmpc/sim/scene.h"

namespace ngpmpc {
class Progress;
}

namespace ngpmpc::sim {

/// Outside every solid the value is exact: the distance to the union is the least distance to
/// any member. Inside, objects standing on the table form one solid with it (their base face
/// is not surface), and so do upright boxes and cylinders stacked on the top face of another
/// (SceneObject::resting_on: neither the stacked base nor the covered part of the top face is
/// surface), so depths inside them are exact too. Where two objects overlap, or inside the
/// table itself, the depth is that of the deepest member solid, a lower bound on the true depth
/// (the Table I grid never samples below the table top, and generated scenes never overlap).
class GroundTruth {
 public:
  explicit GroundTruth(const Scene& scene) : scene_(scene) {}
  const Scene& scene() const { return scene_; }

  /// Signed distance in metres at a point of the base frame. Thread-safe.
  double signedDistance(const Eigen::Vector3d& p_base) const;
  /// Signed distance of the table alone.
  double tableDistance(const Eigen::Vector3d& p_base) const;

  /// The solid whose own surface is nearest to `p_base` (least |signed distance|): an index
  /// into scene().objects, or -1 for the table. For telling where errors lie.
  int nearestPart(const Eigen::Vector3d& p_base) const;

  /// Evaluates the field at every sample of `spec`, on all cores, reporting to `progress`.
  DenseGrid evaluate(const GridSpec& spec, Progress* progress = nullptr) const;

 private:
  Scene scene_;
};

/// Exact signed distance to an axis-aligned box (negative inside).
double boxSignedDistance(const Eigen::AlignedBox3d& box, const Eigen::Vector3d& p);

}  // namespace ngpmpc::sim
