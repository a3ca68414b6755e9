// The scene generator: determinism, its invariants over the tuning seeds (inside the
// workspace, no interpenetration), coverage of what it promises, and exact ground truth on
// stacked objects against a brute-force distance.

#include <gtest/gtest.h>

#include <fstream>
#include <random>
#include <set>

#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/scene_generator.h"
#include "test_scenes.h"

namespace ngpmpc::sim {
namespace {

using Eigen::Vector3d;

std::filesystem::path ycbDir() {
  return std::filesystem::path(NGPMPC_SOURCE_DIR) / ".." / "shared" / "data" / "ycb";
}

GeneratedScene generate(uint32_t seed) {
  SceneGeneratorOptions o;
  o.seed = seed;
  o.ycb_dir = ycbDir();
  return generateScene(o);
}

Scene load(const GeneratedScene& g, const std::string& name) {
  const auto file = std::filesystem::temp_directory_path() / ("ngpmpc_gen_" + name) / "scene.json";
  std::filesystem::remove_all(file.parent_path());
  writeGeneratedScene(g, file);
  return loadScene(file);
}

// Distance from p to the nearest point of the other sign: rays in many directions, each
// marched to its first sign change and bisected there, then more rays in narrowing cones about
// the best one. An upper bound that converges to the true distance.
double bruteForceDistance(const GroundTruth& gt, const Vector3d& p, double max_m) {
  const bool inside = gt.signedDistance(p) < 0;
  auto flips = [&](const Vector3d& q) { return (gt.signedDistance(q) < 0) != inside; };
  double best = max_m;
  Vector3d best_dir = Vector3d::UnitZ();
  auto ray = [&](const Vector3d& d) {
    constexpr double kStep = 5e-4;
    double lo = 0;
    for (double t = kStep; t - kStep < best; t += kStep) {
      if (!flips(p + t * d)) {
        lo = t;
        continue;
      }
      double hi = t;
      while (hi - lo > 1e-8) {
        const double mid = 0.5 * (lo + hi);
        (flips(p + mid * d) ? hi : lo) = mid;
      }
      if (hi < best) {
        best = hi;
        best_dir = d;
      }
      return;
    }
  };
  constexpr int kDirections = 600;
  for (int i = 0; i < kDirections; ++i) {  // a Fibonacci sphere
    const double z = 1 - 2 * (i + 0.5) / kDirections, r = std::sqrt(1 - z * z);
    const double phi = i * M_PI * (3 - std::sqrt(5.0));
    ray(Vector3d(r * std::cos(phi), r * std::sin(phi), z));
  }
  std::mt19937 rng(3);
  std::normal_distribution<double> n(0, 1);
  for (double cone : {0.15, 0.05, 0.015, 0.005}) {
    const Vector3d centre = best_dir;
    for (int i = 0; i < 150; ++i)
      ray((centre + cone * Vector3d(n(rng), n(rng), n(rng))).normalized());
  }
  return best;
}

TEST(SceneGenerator, SameSeedSameSceneOtherSeedOther) {
  const GeneratedScene a = generate(7), b = generate(7), c = generate(8);
  EXPECT_EQ(a.scene.dump(), b.scene.dump());
  EXPECT_NE(a.scene.dump(), c.scene.dump());
  ASSERT_EQ(a.meshes.size(), b.meshes.size());
  for (size_t i = 0; i < a.meshes.size(); ++i) {
    EXPECT_EQ(a.meshes[i].first, b.meshes[i].first);
    EXPECT_EQ(a.meshes[i].second.vertices, b.meshes[i].second.vertices);
  }
}

TEST(SceneGenerator, TuningSeedsStayInsideTheWorkspaceWithoutInterpenetration) {
  std::mt19937 rng(5);
  for (uint32_t seed = 1; seed <= 30; ++seed) {
    const Scene s = load(generate(seed), "inv");
    ASSERT_GE(s.objects.size(), 4u) << seed;
    for (const SceneObject& o : s.objects) {
      // The surface's extent (facet vertices lie on it; 360 facets err by under 4 um).
      Eigen::AlignedBox3d extent;
      for (const Eigen::Vector3f& v : o.shape->tessellate(360).vertices)
        extent.extend(o.T_base_object * v.cast<double>());
      for (int a = 0; a < 3; ++a) {
        EXPECT_GE(extent.min()[a], s.workspace_min[a] - 1e-6) << seed << " " << o.name;
        EXPECT_LE(extent.max()[a], s.workspace_max[a] + 1e-6) << seed << " " << o.name;
      }
      // Nothing sinks into the table: the solid stays above its top (to float precision).
      EXPECT_GE(extent.min().z(), s.table.top_z - 1e-6) << seed << " " << o.name;
    }
    // Points inside the common bounds of two objects are never inside both.
    for (size_t i = 0; i < s.objects.size(); ++i)
      for (size_t j = i + 1; j < s.objects.size(); ++j) {
        const Eigen::AlignedBox3d common =
            s.objects[i].bounds_base.intersection(s.objects[j].bounds_base);
        if (common.isEmpty()) continue;
        std::uniform_real_distribution<double> u(0, 1);
        for (int k = 0; k < 300; ++k) {
          const Vector3d p =
              common.min() + common.sizes().cwiseProduct(Vector3d(u(rng), u(rng), u(rng)));
          auto depth = [&](const SceneObject& o) {
            return o.shape->signedDistance(o.T_base_object.inverse() * p);
          };
          EXPECT_FALSE(depth(s.objects[i]) < -1e-6 && depth(s.objects[j]) < -1e-6)
              << seed << ": " << s.objects[i].name << " and " << s.objects[j].name << " at "
              << p.transpose();
        }
      }
  }
}

TEST(SceneGenerator, TuningSeedsCoverEveryPromisedCase) {
  std::set<std::string> features, shapes;
  int stacks = 0;
  for (uint32_t seed = 1; seed <= 30; ++seed) {
    const GeneratedScene g = generate(seed);
    features.insert(g.features.begin(), g.features.end());
    for (const auto& o : g.scene["objects"]) shapes.insert(o["shape"]["type"].get<std::string>());
    const Scene s = load(g, "cover");
    for (const SceneObject& o : s.objects) stacks += o.resting_on >= 0;
  }
  for (const char* f : {"lying", "tilted", "stacked", "mug_handle", "upturned_bowl", "arch",
                        "shelf", "bracket", "thin", "gap", "edge", "untextured", "dark", "shiny",
                        "ycb", "table:strong", "table:medium", "table:faint", "table:plain"})
    EXPECT_TRUE(features.count(f)) << "no tuning seed covers " << f;
  for (const char* t : {"box", "cylinder", "sphere", "capsule", "bottle", "mug", "bowl", "mesh"})
    EXPECT_TRUE(shapes.count(t)) << "no tuning seed has a " << t;
  // Glued stacks are recognised by the scene reader, not just drawn.
  EXPECT_GT(stacks, 0);
}

TEST(SceneGenerator, WritesAReadableSceneAndRejectsAMissingYcbFolder) {
  const GeneratedScene g = generate(3);
  const Scene s = load(g, "read");
  EXPECT_EQ(s.name, "generated-3");
  EXPECT_EQ(s.objects.size(), g.scene["objects"].size());
  SceneGeneratorOptions o;
  o.ycb_dir = "/nonexistent/ycb";
  try {
    generateScene(o);
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("--ycb-dir"), std::string::npos) << e.what();
  }
}

TEST(SceneGenerator, SeedListsParseAndBadItemsAreNamed) {
  EXPECT_EQ(parseSeedList("1-3,7"), (std::vector<uint32_t>{1, 2, 3, 7}));
  EXPECT_EQ(parseSeedList("1001-1006").size(), 6u);
  for (const char* bad : {"", "a", "3-1", "1,,2", "-4", "1-"}) {
    EXPECT_THROW(parseSeedList(bad), std::invalid_argument) << bad;
  }
}

// Stacks of every kind the reader glues, beside a can lying across a box (a line contact).
const char* kStacks = R"([
  {"name": "base_box", "shape": {"type": "box", "size": [0.12, 0.10, 0.06]},
   "position": [0.4, 0.0, 0.0], "rpy_deg": [0, 0, 20]},
  {"name": "top_box", "shape": {"type": "box", "size": [0.06, 0.05, 0.05]},
   "position": [0.405, 0.01, 0.06], "rpy_deg": [0, 0, -10]},
  {"name": "base_can", "shape": {"type": "cylinder", "radius": 0.06, "height": 0.05},
   "position": [0.6, 0.1, 0.0]},
  {"name": "top_can", "shape": {"type": "cylinder", "radius": 0.03, "height": 0.07},
   "position": [0.61, 0.09, 0.05]},
  {"name": "overhanging_box", "shape": {"type": "box", "size": [0.08, 0.08, 0.04]},
   "position": [0.6, -0.12, 0.0]},
  {"name": "lying_can", "shape": {"type": "cylinder", "radius": 0.02, "height": 0.09},
   "position": [0.6, -0.075, 0.0601], "rpy_deg": [90, 0, 0]}
])";

TEST(GroundTruth, StackedBasesAreGluedToTheTopFaceBelow) {
  const Scene s = test::sceneWith(kStacks);
  EXPECT_EQ(s.objects[1].resting_on, 0);
  EXPECT_EQ(s.objects[3].resting_on, 2);
  EXPECT_EQ(s.objects[0].supports, std::vector<int>{1});
  EXPECT_EQ(s.objects[5].resting_on, -1);  // lying: touches along a line only
  // Under the top box's centre, 1 cm below the contact, the depth is to the base box's sides
  // or to the edge of the covered patch, not to the contact 1 cm above.
  const GroundTruth gt(s);
  const Vector3d p(0.405, 0.01, 0.05);
  EXPECT_LT(gt.signedDistance(p), -0.02);
}

TEST(GroundTruth, StackedAndLyingObjectsMatchABruteForceDistance) {
  const Scene s = test::sceneWith(kStacks);
  const GroundTruth gt(s);
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(-1, 1);
  int inside = 0;
  for (int k = 0; k < 120; ++k) {
    // Near the contacts, where a missing glue would show: around each stacked base.
    const SceneObject& o = s.objects[size_t(k % 2 == 0 ? 1 : 3)];
    const Vector3d c = o.T_base_object.translation();
    const Vector3d p = c + Vector3d(0.05 * u(rng), 0.05 * u(rng), 0.03 * u(rng));
    const double g = gt.signedDistance(p);
    if (std::abs(g) > 0.04 || p.z() < 0.002) continue;
    inside += g < 0;
    const double brute = bruteForceDistance(gt, p, 0.06);
    EXPECT_GE(brute, std::abs(g) - 1e-6) << p.transpose();
    EXPECT_LE(brute, std::abs(g) * 1.002 + 1e-6) << p.transpose() << " gt " << g;
  }
  EXPECT_GT(inside, 20);
}

}  // namespace
}  // namespace ngpmpc::sim
