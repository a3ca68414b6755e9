#include "ngpmpc/sim/profile.h"

#include <cmath>

namespace ngpmpc::sim {

ProfileElement ProfileElement::segment(const Eigen::Vector2d& a, const Eigen::Vector2d& b,
                                       bool base) {
  ProfileElement e;
  e.kind = kSegment;
  e.a = a;
  e.b = b;
  e.base = base;
  return e;
}

ProfileElement ProfileElement::arc(const Eigen::Vector2d& centre, double radius, double angle0,
                                   double angle1) {
  ProfileElement e;
  e.kind = kArc;
  e.centre = centre;
  e.radius = radius;
  e.angle0 = angle0;
  e.angle1 = angle1;
  e.a = centre + radius * Eigen::Vector2d(std::cos(angle0), std::sin(angle0));
  e.b = centre + radius * Eigen::Vector2d(std::cos(angle1), std::sin(angle1));
  return e;
}

double ProfileElement::distance(const Eigen::Vector2d& q) const {
  if (kind == kSegment) {
    const Eigen::Vector2d ab = b - a;
    const double len2 = ab.squaredNorm();
    const double t = len2 > 0 ? std::clamp((q - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
    return (q - (a + t * ab)).norm();
  }
  const Eigen::Vector2d d = q - centre;
  const double r = d.norm();
  const double angle = std::atan2(d.y(), d.x());
  if (r > 0 && angle >= std::min(angle0, angle1) && angle <= std::max(angle0, angle1))
    return std::abs(r - radius);
  return std::min((q - a).norm(), (q - b).norm());
}

Eigen::Vector2d ProfileElement::pointAt(double t) const {
  if (kind == kSegment) return a + t * (b - a);
  const double angle = angle0 + t * (angle1 - angle0);
  return centre + radius * Eigen::Vector2d(std::cos(angle), std::sin(angle));
}

double Profile::distance(const Eigen::Vector2d& q, bool skip_base) const {
  double best = std::numeric_limits<double>::infinity();
  for (const ProfileElement& e : elements_) {
    if (skip_base && e.base) continue;
    best = std::min(best, e.distance(q));
  }
  return best;
}

TriangleMesh Profile::revolve(int segments) const {
  TriangleMesh mesh;
  for (const ProfileElement& e : elements_) {
    const int pieces =
        e.kind == ProfileElement::kSegment
            ? 1
            : std::max(2, int(std::ceil(std::abs(e.angle1 - e.angle0) / (2 * M_PI) * segments)));
    for (int p = 0; p < pieces; ++p) {
      const Eigen::Vector2d q0 = e.pointAt(double(p) / pieces);
      const Eigen::Vector2d q1 = e.pointAt(double(p + 1) / pieces);
      for (int s = 0; s < segments; ++s) {
        const double t0 = 2 * M_PI * s / segments, t1 = 2 * M_PI * (s + 1) / segments;
        auto at = [](const Eigen::Vector2d& q, double t) {
          return Eigen::Vector3f(float(q.x() * std::cos(t)), float(q.x() * std::sin(t)),
                                 float(q.y()));
        };
        mesh.addTriangle(at(q0, t0), at(q0, t1), at(q1, t1));
        mesh.addTriangle(at(q0, t0), at(q1, t1), at(q1, t0));
      }
    }
  }
  return mesh;
}

}  // namespace ngpmpc::sim
