#include "ngpmpc/sim/shapes.h"

#include <cmath>

namespace ngpmpc::sim {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;
using Eigen::Vector3f;

double rhoOf(const Vector3d& p) { return std::hypot(p.x(), p.y()); }

}  // namespace

// --- Box -------------------------------------------------------------------------------------

BoxShape::BoxShape(const Vector3d& size) : half_(0.5 * size) {}

double BoxShape::signedDistance(const Vector3d& p, bool open_base, double) const {
  const Vector3d c(0, 0, half_.z());
  const Vector3d q = (p - c).cwiseAbs() - half_;
  const double outside = q.cwiseMax(0.0).norm();
  if (outside > 0) return outside;
  if (open_base) {
    // Depth to the four sides and the top only; the bottom face is glued to the table.
    const double depth =
        std::min({half_.x() - std::abs(p.x()), half_.y() - std::abs(p.y()), 2 * half_.z() - p.z()});
    return -depth;
  }
  return q.maxCoeff();
}

Eigen::AlignedBox3d BoxShape::bounds() const {
  return {Vector3d(-half_.x(), -half_.y(), 0), Vector3d(half_.x(), half_.y(), 2 * half_.z())};
}

TriangleMesh BoxShape::tessellate(int) const {
  TriangleMesh m;
  const Vector3f h = half_.cast<float>();
  auto v = [&](int i) {
    return Vector3f((i & 1) ? h.x() : -h.x(), (i & 2) ? h.y() : -h.y(), (i & 4) ? 2 * h.z() : 0);
  };
  // Each face as two triangles, wound outwards.
  const int faces[6][4] = {{0, 2, 3, 1}, {4, 5, 7, 6}, {0, 1, 5, 4},
                           {2, 6, 7, 3}, {0, 4, 6, 2}, {1, 3, 7, 5}};
  for (const auto& f : faces) {
    m.addTriangle(v(f[0]), v(f[1]), v(f[2]));
    m.addTriangle(v(f[0]), v(f[2]), v(f[3]));
  }
  return m;
}

// --- Solids of revolution --------------------------------------------------------------------

RevolvedShape RevolvedShape::cylinder(double r, double h) {
  RevolvedShape s;
  s.kind_ = Kind::kCylinder;
  s.radius_ = r;
  s.height_ = h;
  s.profile_.add(ProfileElement::segment({0, 0}, {r, 0}, /*base=*/true));
  s.profile_.add(ProfileElement::segment({r, 0}, {r, h}));
  s.profile_.add(ProfileElement::segment({r, h}, {0, h}));
  return s;
}

RevolvedShape RevolvedShape::sphere(double r) {
  RevolvedShape s;
  s.kind_ = Kind::kSphere;
  s.radius_ = r;
  s.height_ = 2 * r;
  s.profile_.add(ProfileElement::arc({0, r}, r, -M_PI / 2, M_PI / 2));
  return s;
}

RevolvedShape RevolvedShape::capsule(double r, double h) {
  RevolvedShape s;
  s.kind_ = Kind::kCapsule;
  s.radius_ = r;
  s.height_ = h;
  s.profile_.add(ProfileElement::arc({0, r}, r, -M_PI / 2, 0));
  if (h - 2 * r > 0) s.profile_.add(ProfileElement::segment({r, r}, {r, h - r}));
  s.profile_.add(ProfileElement::arc({0, h - r}, r, 0, M_PI / 2));
  return s;
}

RevolvedShape RevolvedShape::bottle(const std::vector<Vector2d>& points) {
  RevolvedShape s;
  s.kind_ = Kind::kBottle;
  s.points_ = points;
  s.height_ = points.back().y();
  for (const Vector2d& p : points) s.radius_ = std::max(s.radius_, p.x());
  s.profile_.add(ProfileElement::segment({0, points.front().y()}, points.front(), /*base=*/true));
  for (size_t i = 0; i + 1 < points.size(); ++i)
    s.profile_.add(ProfileElement::segment(points[i], points[i + 1]));
  s.profile_.add(ProfileElement::segment(points.back(), {0, points.back().y()}));
  return s;
}

RevolvedShape RevolvedShape::bowl(double r, double h, double w) {
  RevolvedShape s;
  s.kind_ = Kind::kBowl;
  s.radius_ = r;
  s.height_ = h;
  s.wall_ = w;
  const double ri = r - w;
  // Outer sphere from the bottom up to the rim plane z = h.
  const double a_out = std::asin(std::clamp((h - r) / r, -1.0, 1.0));
  s.profile_.add(ProfileElement::arc({0, r}, r, -M_PI / 2, a_out));
  const double rho_out = std::sqrt(std::max(0.0, r * r - (h - r) * (h - r)));
  if (h > w && ri > 0) {
    // The inner sphere reaches below the rim: the rim is an annulus and the inside is hollow.
    const double a_in = std::asin(std::clamp((h - r) / ri, -1.0, 1.0));
    const double rho_in = std::sqrt(std::max(0.0, ri * ri - (h - r) * (h - r)));
    s.profile_.add(ProfileElement::segment({rho_out, h}, {rho_in, h}));
    s.profile_.add(ProfileElement::arc({0, r}, ri, a_in, -M_PI / 2));
  } else {
    s.profile_.add(ProfileElement::segment({rho_out, h}, {0, h}));
  }
  return s;
}

RevolvedShape RevolvedShape::cup(double r, double h, double w) {
  RevolvedShape s;
  s.kind_ = Kind::kCup;
  s.radius_ = r;
  s.height_ = h;
  s.wall_ = w;
  const double ri = r - w;
  s.profile_.add(ProfileElement::segment({0, 0}, {r, 0}, /*base=*/true));
  s.profile_.add(ProfileElement::segment({r, 0}, {r, h}));
  s.profile_.add(ProfileElement::segment({r, h}, {ri, h}));
  s.profile_.add(ProfileElement::segment({ri, h}, {ri, w}));
  s.profile_.add(ProfileElement::segment({ri, w}, {0, w}));
  return s;
}

std::string RevolvedShape::type() const {
  switch (kind_) {
    case Kind::kCylinder:
      return "cylinder";
    case Kind::kSphere:
      return "sphere";
    case Kind::kCapsule:
      return "capsule";
    case Kind::kBottle:
      return "bottle";
    case Kind::kBowl:
      return "bowl";
    case Kind::kCup:
      return "cup";
  }
  return "?";
}

bool RevolvedShape::inside(double rho, double z) const {
  switch (kind_) {
    case Kind::kCylinder:
      return rho <= radius_ && z >= 0 && z <= height_;
    case Kind::kSphere:
      return std::hypot(rho, z - radius_) <= radius_;
    case Kind::kCapsule: {
      const double zc = std::clamp(z, radius_, height_ - radius_);
      return std::hypot(rho, z - zc) <= radius_;
    }
    case Kind::kBottle: {
      if (z < 0 || z > height_) return false;
      for (size_t i = 0; i + 1 < points_.size(); ++i) {
        if (z <= points_[i + 1].y()) {
          const double t = (z - points_[i].y()) / (points_[i + 1].y() - points_[i].y());
          return rho <= points_[i].x() + t * (points_[i + 1].x() - points_[i].x());
        }
      }
      return false;
    }
    case Kind::kBowl: {
      const double d = std::hypot(rho, z - radius_);
      return z <= height_ && d <= radius_ && d >= radius_ - wall_;
    }
    case Kind::kCup:
      return rho <= radius_ && z >= 0 && z <= height_ && !(rho < radius_ - wall_ && z > wall_);
  }
  return false;
}

double RevolvedShape::signedDistance(const Vector3d& p, bool open_base, double) const {
  const double rho = rhoOf(p);
  const bool in = inside(rho, p.z());
  const double d = profile_.distance({rho, p.z()}, open_base && in);
  return in ? -d : d;
}

Eigen::AlignedBox3d RevolvedShape::bounds() const {
  return {Vector3d(-radius_, -radius_, 0), Vector3d(radius_, radius_, height_)};
}

TriangleMesh RevolvedShape::tessellate(int segments) const { return profile_.revolve(segments); }

// --- Mug -------------------------------------------------------------------------------------

MugShape::MugShape(double radius, double height, double wall, double handle_radius,
                   double handle_thickness)
    : cup_(RevolvedShape::cup(radius, height, wall)),
      radius_(radius),
      height_(height),
      handle_R_(handle_radius),
      tube_r_(0.5 * handle_thickness) {}

bool MugShape::insideHandle(const Vector3d& q) const {
  if (q.x() < 0) return false;
  const double ring = std::hypot(q.x(), q.z()) - handle_R_;
  return ring * ring + q.y() * q.y() <= tube_r_ * tube_r_;
}

double MugShape::handleDistance(const Vector3d& q) const {
  // Cut discs at x = radius (q.x = 0), centred at z = +-R, radius tube_r.
  double best = std::numeric_limits<double>::infinity();
  for (double zc : {handle_R_, -handle_R_}) {
    const double s = std::hypot(q.y(), q.z() - zc);
    best = std::min(best, s <= tube_r_ ? std::abs(q.x()) : std::hypot(q.x(), s - tube_r_));
  }
  // The torus patch: the nearest point of a surface of revolution (here about the y axis
  // through the handle centre) lies in the query's own meridian, which is on the patch
  // exactly when q.x >= 0; otherwise the patch's nearest points are on the cut circles.
  if (q.x() >= 0) {
    const double ring = std::hypot(q.x(), q.z()) - handle_R_;
    best = std::min(best, std::abs(std::hypot(ring, q.y()) - tube_r_));
  }
  return best;
}

double MugShape::signedDistance(const Vector3d& p, bool open_base, double) const {
  const double rho = rhoOf(p);
  const Vector3d q = p - Vector3d(radius_, 0, 0.5 * height_);
  const bool in = cup_.inside(rho, p.z()) || insideHandle(q);
  const double d = std::min(cup_.profileDistance(rho, p.z(), open_base && in), handleDistance(q));
  return in ? -d : d;
}

Eigen::AlignedBox3d MugShape::bounds() const {
  return {Vector3d(-radius_, -radius_, std::min(0.0, 0.5 * height_ - handle_R_ - tube_r_)),
          Vector3d(radius_ + handle_R_ + tube_r_, radius_,
                   std::max(height_, 0.5 * height_ + handle_R_ + tube_r_))};
}

TriangleMesh MugShape::tessellate(int segments) const {
  TriangleMesh m = cup_.tessellate(segments);
  const Vector3d c(radius_, 0, 0.5 * height_);
  const int major = std::max(4, segments / 2), minor = std::max(8, segments / 4);
  auto torus = [&](double u, double v) {  // u in [-pi/2, pi/2] around the ring, v around tube
    const double ring = handle_R_ + tube_r_ * std::cos(v);
    return Vector3f(float(c.x() + ring * std::cos(u)), float(tube_r_ * std::sin(v)),
                    float(c.z() + ring * std::sin(u)));
  };
  for (int i = 0; i < major; ++i) {
    const double u0 = -M_PI / 2 + M_PI * i / major, u1 = -M_PI / 2 + M_PI * (i + 1) / major;
    for (int j = 0; j < minor; ++j) {
      const double v0 = 2 * M_PI * j / minor, v1 = 2 * M_PI * (j + 1) / minor;
      m.addTriangle(torus(u0, v0), torus(u1, v1), torus(u1, v0));  // wound outwards
      m.addTriangle(torus(u0, v0), torus(u0, v1), torus(u1, v1));
    }
  }
  for (double u : {-M_PI / 2, M_PI / 2}) {  // the cut discs, facing -x
    const Vector3f centre(float(c.x()), 0.0f, float(c.z() + handle_R_ * std::sin(u)));
    for (int j = 0; j < minor; ++j) {
      const Vector3f a = torus(u, 2 * M_PI * j / minor), b = torus(u, 2 * M_PI * (j + 1) / minor);
      if (u < 0)
        m.addTriangle(centre, b, a);
      else
        m.addTriangle(centre, a, b);
    }
  }
  return m;
}

}  // namespace ngpmpc::sim
