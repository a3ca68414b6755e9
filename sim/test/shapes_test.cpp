// Exact distances of the analytic shapes: closed forms, a brute-force reference, invariants.

#include <gtest/gtest.h>

#include <random>

#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/mesh_shape.h"
#include "ngpmpc/sim/shapes.h"
#include "ngpmpc/sim/winding_number.h"
#include "test_scenes.h"

namespace ngpmpc::sim {
namespace {

using Eigen::Vector3d;

Vector3d randomPoint(std::mt19937_64& rng, const Vector3d& lo, const Vector3d& hi) {
  std::uniform_real_distribution<double> u(0, 1);
  return lo + Vector3d(u(rng), u(rng), u(rng)).cwiseProduct(hi - lo);
}

// Distance to a union of table box and one object, in closed form, for points above the table
// top (where the union's surface is the object's surface plus the table top outside it).
TEST(ClosedForm, SphereOnTable) {
  const double r = 0.05;
  const Vector3d c(0.5, 0.1, r);
  const GroundTruth gt(test::sceneWith(
      R"([{"shape": {"type": "sphere", "radius": 0.05}, "position": [0.5, 0.1, 0.0]}])"));
  std::mt19937_64 rng(1);
  int inside = 0;
  for (int n = 0; n < 100000; ++n) {
    const Vector3d p = randomPoint(rng, Vector3d(0.4, 0.0, 0.0), Vector3d(0.6, 0.2, 0.15));
    const double expected = std::min((p - c).norm() - r, p.z());
    inside += expected < 0;
    ASSERT_NEAR(gt.signedDistance(p), expected, 1e-5) << p.transpose();
  }
  EXPECT_GT(inside, 5000);
}

TEST(ClosedForm, BoxOnTable) {
  // 10 x 6 x 8 cm box, yawed by 30 degrees. Its base is glued to the table: inside, the depth is
  // to the four sides and the top only.
  const GroundTruth gt(test::sceneWith(
      R"([{"shape": {"type": "box", "size": [0.1, 0.06, 0.08]}, "position": [0.5, 0.0, 0.0],
           "rpy_deg": [0, 0, 30]}])"));
  const Eigen::Isometry3d T = poseFromRpyDeg({0.5, 0, 0}, {0, 0, 30});
  const Vector3d h(0.05, 0.03, 0.04);
  std::mt19937_64 rng(2);
  int inside = 0;
  for (int n = 0; n < 100000; ++n) {
    const Vector3d p = randomPoint(rng, Vector3d(0.4, -0.1, 0.0), Vector3d(0.6, 0.1, 0.12));
    const Vector3d q = T.inverse() * p - Vector3d(0, 0, h.z());
    const Vector3d d = q.cwiseAbs() - h;
    double expected;
    if (d.maxCoeff() > 0) {
      expected = std::min(d.cwiseMax(0.0).norm(), p.z());
    } else {
      ++inside;
      expected = -std::min({-d.x(), -d.y(), h.z() - q.z()});
    }
    ASSERT_NEAR(gt.signedDistance(p), expected, 1e-5) << p.transpose();
  }
  EXPECT_GT(inside, 5000);
}

TEST(ClosedForm, CylinderOnTable) {
  const double r = 0.04, hgt = 0.1;
  const GroundTruth gt(test::sceneWith(
      R"([{"shape": {"type": "cylinder", "radius": 0.04, "height": 0.1}, "position": [0.5, 0.0, 0.0]}])"));
  std::mt19937_64 rng(3);
  int inside = 0;
  for (int n = 0; n < 100000; ++n) {
    const Vector3d p = randomPoint(rng, Vector3d(0.42, -0.08, 0.0), Vector3d(0.58, 0.08, 0.14));
    const double rho = std::hypot(p.x() - 0.5, p.y());
    double expected;
    if (rho <= r && p.z() <= hgt) {
      ++inside;
      expected = -std::min(r - rho, hgt - p.z());  // base glued to the table
    } else {
      const double dr = std::max(rho - r, 0.0), dz = std::max(p.z() - hgt, 0.0);
      expected = std::min(std::hypot(dr, dz), p.z());
    }
    ASSERT_NEAR(gt.signedDistance(p), expected, 1e-5) << p.transpose();
  }
  EXPECT_GT(inside, 5000);
}

TEST(Mug, HandleHoleAndOpenTopAreOutsideWallIsInside) {
  const MugShape mug(0.04, 0.095, 0.006, 0.03, 0.012);
  // The hole of the handle: between the cup and the handle's ring, on the handle's plane.
  EXPECT_GT(mug.signedDistance(Vector3d(0.04 + 0.015, 0, 0.0475), false), 0.0);
  // The open top: inside the cup's cavity, below the rim.
  EXPECT_GT(mug.signedDistance(Vector3d(0, 0, 0.08), false), 0.0);
  EXPECT_NEAR(mug.signedDistance(Vector3d(0, 0, 0.08), false), 0.034, 1e-12);  // to inner wall
  // The wall and the bottom are solid.
  EXPECT_LT(mug.signedDistance(Vector3d(0.037, 0, 0.05), false), 0.0);
  EXPECT_NEAR(mug.signedDistance(Vector3d(0.037, 0, 0.05), false), -0.003, 1e-12);
  EXPECT_LT(mug.signedDistance(Vector3d(0, 0, 0.003), false), 0.0);
  // The handle's tube is solid, at its centre line.
  EXPECT_NEAR(mug.signedDistance(Vector3d(0.04 + 0.03, 0, 0.0475), false), -0.006, 1e-12);
}

// The slow, obviously correct reference: distance to a very fine tessellation of the same
// surface, sign from its exact winding number. It differs from the exact field by at most the
// chord error of the tessellation.
struct Reference {
  explicit Reference(const Shape& shape) : mesh(shape.tessellate(256)), winding(mesh, 2.0) {
    for (const auto& t : mesh.triangles)
      tris.push_back({mesh.vertices[t[0]].cast<double>(), mesh.vertices[t[1]].cast<double>(),
                      mesh.vertices[t[2]].cast<double>()});
  }
  double operator()(const Vector3d& p) const {
    double best = 1e9;
    for (const auto& t : tris) {
      // Closest point by projecting onto the plane and clamping along the edges.
      best = std::min(best, pointTriangle(p, t[0], t[1], t[2]));
    }
    return winding.exact(p) > 0.5 ? -best : best;
  }
  static double pointTriangle(const Vector3d& p, const Vector3d& a, const Vector3d& b,
                              const Vector3d& c) {
    const Vector3d n = (b - a).cross(c - a).normalized();
    const Vector3d q = p - n * n.dot(p - a);
    auto inside = [&](const Vector3d& u, const Vector3d& v) {
      return n.dot((v - u).cross(q - u)) >= 0;
    };
    if (inside(a, b) && inside(b, c) && inside(c, a)) return (p - q).norm();
    auto seg = [&](const Vector3d& u, const Vector3d& v) {
      const double t = std::clamp((p - u).dot(v - u) / (v - u).squaredNorm(), 0.0, 1.0);
      return (p - (u + t * (v - u))).norm();
    };
    return std::min({seg(a, b), seg(b, c), seg(c, a)});
  }
  TriangleMesh mesh;
  WindingNumber winding;
  std::vector<std::array<Vector3d, 3>> tris;
};

struct ShapeCase {
  const char* name;
  std::shared_ptr<Shape> shape;
};

class ShapeReference : public ::testing::TestWithParam<ShapeCase> {};

TEST_P(ShapeReference, MatchesBruteForceOfFineTessellation) {
  const Shape& shape = *GetParam().shape;
  const Reference reference(shape);
  Eigen::AlignedBox3d box = shape.bounds();
  const Vector3d pad = Vector3d::Constant(0.02);
  std::mt19937_64 rng(7);
  for (int n = 0; n < 200; ++n) {
    const Vector3d p = randomPoint(rng, box.min() - pad, box.max() + pad);
    const double exact = shape.signedDistance(p, false);
    // 256 facets: chord error below 4e-6 m for these radii; sign flips only within it.
    ASSERT_NEAR(exact, reference(p), 2e-5) << GetParam().name << " at " << p.transpose();
  }
}

TEST_P(ShapeReference, GradientHasUnitNormAwayFromMedialAxis) {
  const Shape& shape = *GetParam().shape;
  std::mt19937_64 rng(8);
  const Eigen::AlignedBox3d box = shape.bounds();
  int checked = 0;
  for (int n = 0; n < 2000 && checked < 200; ++n) {
    const Vector3d p = randomPoint(rng, box.min() - Vector3d::Constant(0.03),
                                   box.max() + Vector3d::Constant(0.03));
    const double h = 1e-6;
    Vector3d g;
    for (int a = 0; a < 3; ++a) {
      Vector3d e = Vector3d::Zero();
      e[a] = h;
      g[a] = (shape.signedDistance(p + e, false) - shape.signedDistance(p - e, false)) / (2 * h);
    }
    // Only outside, where no medial axis lies beyond a convex-ish shell's kinks.
    if (shape.signedDistance(p, false) < 0.002) continue;
    ++checked;
    EXPECT_NEAR(g.norm(), 1.0, 1e-3) << GetParam().name << " at " << p.transpose();
  }
  EXPECT_GT(checked, 50);
}

INSTANTIATE_TEST_SUITE_P(
    AllShapes, ShapeReference,
    ::testing::Values(
        ShapeCase{"box", std::make_shared<BoxShape>(Vector3d(0.08, 0.05, 0.1))},
        ShapeCase{"cylinder", std::make_shared<RevolvedShape>(RevolvedShape::cylinder(0.03, 0.1))},
        ShapeCase{"sphere", std::make_shared<RevolvedShape>(RevolvedShape::sphere(0.04))},
        ShapeCase{"capsule", std::make_shared<RevolvedShape>(RevolvedShape::capsule(0.02, 0.1))},
        ShapeCase{"bottle",
                  std::make_shared<RevolvedShape>(RevolvedShape::bottle(
                      {{0.03, 0.0}, {0.035, 0.02}, {0.035, 0.1}, {0.012, 0.14}, {0.012, 0.16}}))},
        ShapeCase{"bowl", std::make_shared<RevolvedShape>(RevolvedShape::bowl(0.06, 0.045, 0.006))},
        ShapeCase{"mug", std::make_shared<MugShape>(0.04, 0.09, 0.006, 0.028, 0.01)}),
    [](const ::testing::TestParamInfo<ShapeCase>& info) { return std::string(info.param.name); });

TEST(Bowl, CavityIsOutsideShellIsInside) {
  const RevolvedShape bowl = RevolvedShape::bowl(0.08, 0.06, 0.006);
  EXPECT_GT(bowl.signedDistance(Vector3d(0, 0, 0.03), false), 0);                 // in the cavity
  EXPECT_NEAR(bowl.signedDistance(Vector3d(0, 0, 0.003), false), -0.003, 1e-12);  // bottom shell
  EXPECT_GT(bowl.signedDistance(Vector3d(0, 0, 0.07), false), 0);                 // above the rim
}

TEST(OpenBase, OnlyChangesInsideDepthNearTheBase) {
  const RevolvedShape cyl = RevolvedShape::cylinder(0.04, 0.1);
  const Vector3d near_base(0, 0, 0.005);
  EXPECT_NEAR(cyl.signedDistance(near_base, false), -0.005, 1e-12);
  EXPECT_NEAR(cyl.signedDistance(near_base, true), -0.04, 1e-12);
  const Vector3d outside(0.06, 0, 0.05);
  EXPECT_EQ(cyl.signedDistance(outside, false), cyl.signedDistance(outside, true));
}

}  // namespace
}  // namespace ngpmpc::sim
