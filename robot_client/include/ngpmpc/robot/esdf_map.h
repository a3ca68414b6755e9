#pragma once
// The controller's view of the world: an ESDF grid queried for distance and gradient.
//
// Policy outside the grid (stated, conservative): above and beside the grid the distance is
// extrapolated from the nearest grid sample plus the distance to the grid's box, which is exact
// when the grid covers every obstacle (the ESDFs of this project cover the workspace, where the
// scene format puts all obstacles); below the grid's floor, which sits at or under the table top,
// space is solid: the value is at most the (negative) height below the floor. Non-finite grid
// values read as -1 m (occupied), so a corrupt map stops motion instead of inviting it.

#include <Eigen/Core>

#include "ngpmpc/common/dense_grid.h"

namespace ngpmpc::robot {

class EsdfMap {
 public:
  EsdfMap() = default;
  explicit EsdfMap(DenseGrid grid);

  /// Distance in metres (negative inside) at a base-frame point; never allocates; thread-safe.
  double distance(const Eigen::Vector3d& p) const;
  /// Distance and gradient (unit-ish, 1/m); the gradient points away from obstacles.
  double distanceAndGradient(const Eigen::Vector3d& p, Eigen::Vector3d* gradient) const;
  /// Top of the grid (metres): spheres more than their radius plus a margin above it are free.
  double topZ() const { return top_z_; }
  const DenseGrid& grid() const { return grid_; }
  bool empty() const { return grid_.values().empty(); }
  /// False when the map is empty or held non-finite values: a controller must not move on it.
  bool valid() const { return !empty() && non_finite_ == 0; }
  int64_t nonFiniteCount() const { return non_finite_; }

 private:
  DenseGrid grid_;
  Eigen::Vector3d lo_ = Eigen::Vector3d::Zero(), hi_ = Eigen::Vector3d::Zero();
  Eigen::Vector3d inv_voxel_ = Eigen::Vector3d::Ones();
  bool fast_ = false;  // every axis has at least two samples: the direct trilinear path applies
  double top_z_ = 0;
  int64_t non_finite_ = 0;
};

}  // namespace ngpmpc::robot
