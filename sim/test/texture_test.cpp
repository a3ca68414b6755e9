#include <gtest/gtest.h>

#include <random>

#include "ngpmpc/sim/texture.h"

namespace ngpmpc::sim {
namespace {

TEST(Texture, EveryKindIsDeterministicInRangeAndVaries) {
  for (const char* name : {"plain", "checker", "stripes", "noise", "wood", "dots", "labels"}) {
    Material m;
    ASSERT_TRUE(parseTexture(name, &m.texture)) << name;
    EXPECT_STREQ(textureName(m.texture), name);
    m.color = {0.8, 0.2, 0.1};
    m.color2 = {0.1, 0.3, 0.9};
    m.seed = 5;
    std::mt19937_64 rng(1);
    std::uniform_real_distribution<double> u(-0.1, 0.1);
    double min_red = 1, max_red = 0;
    for (int n = 0; n < 2000; ++n) {
      const Eigen::Vector3d p(u(rng), u(rng), u(rng));
      const Eigen::Vector3d c = albedo(m, p);
      ASSERT_TRUE((c.array() >= 0).all() && (c.array() <= 1).all()) << name;
      ASSERT_EQ(c, albedo(m, p)) << name;
      min_red = std::min(min_red, c.x());
      max_red = std::max(max_red, c.x());
    }
    // Patterned textures mix the two colours; plain only carries the fine grain.
    if (m.texture == TextureKind::kPlain)
      EXPECT_LT(max_red - min_red, 0.2) << name;
    else
      EXPECT_GT(max_red - min_red, 0.4) << name;
  }
  TextureKind k;
  EXPECT_FALSE(parseTexture("marble", &k));
}

TEST(Texture, SeedChangesTheNoise) {
  int differ = 0;
  for (int n = 0; n < 100; ++n) {
    const Eigen::Vector3d p(0.37 * n, 0.11 * n, 0.05 * n);
    differ += valueNoise(p, 1) != valueNoise(p, 2);
  }
  EXPECT_GT(differ, 90);
}

}  // namespace
}  // namespace ngpmpc::sim
