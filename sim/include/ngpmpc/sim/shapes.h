#pragma once
// The analytic shapes of the scene format (see spec/scene-format.md for their definitions).
// Parameters are validated by the scene reader; constructors assume valid values.

#include <vector>

#include "ngpmpc/sim/profile.h"
#include "ngpmpc/sim/shape.h"

namespace ngpmpc::sim {

/// Box of `size` from z = 0 to z = size.z, centred on the z axis.
class BoxShape final : public Shape {
 public:
  explicit BoxShape(const Eigen::Vector3d& size);
  std::string type() const override { return "box"; }
  double signedDistance(const Eigen::Vector3d& p, bool open_base,
                        double bound = std::numeric_limits<double>::infinity()) const override;
  Eigen::AlignedBox3d bounds() const override;
  TriangleMesh tessellate(int segments) const override;
  Eigen::Vector3d size() const { return 2 * half_; }

 private:
  Eigen::Vector3d half_;
};

/// A solid of revolution about z: exact distance through its meridian profile, and an exact
/// inside test of its own. Cylinder, sphere, capsule, bottle and bowl are made by the factories.
class RevolvedShape final : public Shape {
 public:
  enum class Kind { kCylinder, kSphere, kCapsule, kBottle, kBowl, kCup };
  static RevolvedShape cylinder(double radius, double height);
  static RevolvedShape sphere(double radius);
  static RevolvedShape capsule(double radius, double height);
  /// `profile` as (r, z) pairs, z strictly increasing from 0.
  static RevolvedShape bottle(const std::vector<Eigen::Vector2d>& profile);
  static RevolvedShape bowl(double radius, double height, double wall);
  /// The mug's cup: outer cylinder minus the inner cylinder from z = wall up (open top).
  static RevolvedShape cup(double radius, double height, double wall);

  std::string type() const override;
  double signedDistance(const Eigen::Vector3d& p, bool open_base,
                        double bound = std::numeric_limits<double>::infinity()) const override;
  Eigen::AlignedBox3d bounds() const override;
  TriangleMesh tessellate(int segments) const override;
  bool inside(double rho, double z) const;
  Kind kind() const { return kind_; }
  double radius() const { return radius_; }  ///< the largest radius of the profile
  double height() const { return height_; }
  double profileDistance(double rho, double z, bool skip_base) const {
    return profile_.distance({rho, z}, skip_base);
  }

 private:
  Kind kind_ = Kind::kCylinder;
  double radius_ = 0, height_ = 0, wall_ = 0;
  std::vector<Eigen::Vector2d> points_;  // bottle profile
  Profile profile_;
};

/// Cup plus a half-torus handle in the x-z plane at x >= radius (see the spec).
class MugShape final : public Shape {
 public:
  MugShape(double radius, double height, double wall, double handle_radius,
           double handle_thickness);
  std::string type() const override { return "mug"; }
  double signedDistance(const Eigen::Vector3d& p, bool open_base,
                        double bound = std::numeric_limits<double>::infinity()) const override;
  Eigen::AlignedBox3d bounds() const override;
  TriangleMesh tessellate(int segments) const override;

 private:
  bool insideHandle(const Eigen::Vector3d& q) const;
  double handleDistance(const Eigen::Vector3d& q) const;  // q relative to the handle centre
  RevolvedShape cup_;
  double radius_, height_, handle_R_, tube_r_;
};

}  // namespace ngpmpc::sim
