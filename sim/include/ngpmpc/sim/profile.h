#pragma once
// A 2D profile in the meridian half-plane (rho >= 0, z) made of line segments and circular arcs.
//
// For a solid of revolution about z, the nearest surface point of any point lies in the same
// meridian half-plane, so the exact 3D distance is the 2D distance from (rho, z) to the profile.
// Cylinders, spheres, capsules, bottles, bowls and the mug's cup all reduce to this.

#include <Eigen/Core>
#include <vector>

#include "ngpmpc/sim/shape.h"

namespace ngpmpc::sim {

struct ProfileElement {
  enum Kind { kSegment, kArc } kind = kSegment;
  Eigen::Vector2d a, b;  ///< segment end points (rho, z)
  Eigen::Vector2d centre;
  double radius = 0.0;
  double angle0 = 0.0,
         angle1 = 0.0;  ///< arc from angle0 to angle1 (radians, in [-pi, pi]; either order)
  bool base = false;    ///< part of the base face on z = 0 (ignored inside with open_base)

  static ProfileElement segment(const Eigen::Vector2d& a, const Eigen::Vector2d& b,
                                bool base = false);
  static ProfileElement arc(const Eigen::Vector2d& centre, double radius, double angle0,
                            double angle1);
  double distance(const Eigen::Vector2d& q) const;
  Eigen::Vector2d pointAt(double t) const;  ///< t in [0, 1] along the element
};

/// Elements form one chain with the solid on its left (counterclockwise in the (rho, z) plane),
/// so that the revolved triangles face outwards.
class Profile {
 public:
  void add(const ProfileElement& e) { elements_.push_back(e); }
  const std::vector<ProfileElement>& elements() const { return elements_; }
  /// Unsigned distance from (rho, z) to the profile, skipping base elements if asked.
  double distance(const Eigen::Vector2d& q, bool skip_base) const;
  /// The surface of revolution of the profile, `segments` facets around; arcs are split so
  /// that their chord error matches.
  TriangleMesh revolve(int segments) const;

 private:
  std::vector<ProfileElement> elements_;
};

}  // namespace ngpmpc::sim
