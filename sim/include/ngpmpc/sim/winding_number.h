#pragma once
// Generalized winding number of a triangle soup (Jacobson et al. 2013), evaluated fast with a
// bounding-volume hierarchy and the far-field dipole approximation (Barill et al. 2018).
//
// Written here because none of the project's libraries offers it: Embree and OpenVDB answer
// distance and ray queries, but their inside tests are ray parity or flood fills, which a
// scanned mesh with a few open or non-manifold edges defeats. The winding number degrades
// gracefully: it is near 1 inside and near 0 outside even with small holes.

#include <Eigen/Core>
#include <vector>

#include "ngpmpc/sim/shape.h"

namespace ngpmpc::sim {

class WindingNumber {
 public:
  /// `beta` is the far-field ratio: a cluster is approximated once the query is farther than
  /// beta times its radius from its centre. Measured on the YCB mustard bottle (16 k triangles,
  /// 300 points around it): largest error 0.059 at beta 2, 0.020 at 3, 0.010 at 4, for 0.45,
  /// 1.1 and 2.1 us a query. 4 keeps the inside test far from its 0.5 threshold.
  explicit WindingNumber(const TriangleMesh& mesh, double beta = 4.0);
  /// Winding number at p: about 1 inside an outward-oriented closed surface, 0 outside.
  double operator()(const Eigen::Vector3d& p) const { return evaluate(p, beta_); }
  /// Winding number at p with the far-field ratio `beta`.
  double evaluate(const Eigen::Vector3d& p, double beta) const;
  /// p is inside (winding number above 0.5). A coarse evaluation (beta 2, error below 0.06
  /// as measured above) decides when it is clearly away from 0.5; otherwise the accurate one.
  bool inside(const Eigen::Vector3d& p) const;
  /// The exact sum over every triangle (the slow reference the fast version is tested against).
  double exact(const Eigen::Vector3d& p) const;

 private:
  struct Node {
    Eigen::Vector3d centre, area_normal;  // area-weighted centroid and sum of area vectors
    double radius = 0;
    int first = 0, count = 0;   // leaf triangle range, or
    int left = -1, right = -1;  // children
  };
  int build(int first, int count);
  double solidAngle(int tri, const Eigen::Vector3d& p) const;
  double evaluate(int node, const Eigen::Vector3d& p, double beta) const;

  std::vector<Eigen::Vector3d> v0_, v1_, v2_;
  std::vector<int> order_;
  std::vector<Node> nodes_;
  double beta_;
};

}  // namespace ngpmpc::sim
