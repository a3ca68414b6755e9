// The CPU trainer's components on their own: the occupancy grid and marcher, the per-frame
// corrections, the environment map, and Adam over a buffer in segments.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "cpu/environment_map.h"
#include "cpu/frame_corrections.h"
#include "cpu/occupancy_grid.h"

namespace ngpmpc::recon::cpu {
namespace {

SceneBox unitBox() {
  SceneBox b;
  b.min_m = Eigen::Vector3d(-0.5, -0.5, -0.5);
  b.side_m = 1.0;
  return b;
}

TrainerConfig smallGrid() {
  TrainerConfig c;
  c.occupancy_resolution = 16;
  c.cascades = 2;
  c.occupancy_warmup_fraction = 0;
  c.occupancy_decay = 0.5;
  c.iterations = 100;
  return c;
}

TEST(OccupancyGrid, TheForegroundCubeMapsLinearlyAndTheOutsideIsContracted) {
  const OccupancyGrid grid(smallGrid(), unitBox());
  float u[3];
  const float centre[3] = {0, 0, 0}, corner[3] = {0.5f, -0.5f, 0.5f}, far[3] = {40, 0, 0};
  grid.toUnit(centre, u);
  for (float x : u) EXPECT_FLOAT_EQ(x, 0.5f);
  grid.toUnit(corner, u);
  EXPECT_FLOAT_EQ(u[0], 0.75f);
  EXPECT_FLOAT_EQ(u[1], 0.25f);
  EXPECT_TRUE(OccupancyGrid::inForeground(u));
  grid.toUnit(far, u);
  EXPECT_GT(u[0], 0.75f);
  EXPECT_LT(u[0], 1.f);
  EXPECT_FALSE(OccupancyGrid::inForeground(u));
  EXPECT_EQ(grid.cascadeOf(centre), 0);
  const float outer[3] = {0.9f, 0, 0}, beyond[3] = {1.5f, 0, 0};
  EXPECT_EQ(grid.cascadeOf(outer), 1);
  EXPECT_GE(grid.cascadeOf(beyond), 2);
}

// Marches o + t d from t0 at the grid's fine step into scratch buffers; returns the count.
int64_t marchCount(const OccupancyGrid& grid, const float* o, const float* d, float t0, int64_t max,
                   int64_t* fg = nullptr) {
  std::vector<float> unit(3 * static_cast<size_t>(max)), t(static_cast<size_t>(max)),
      dt(static_cast<size_t>(max));
  return grid.march(o, d, t0, max, grid.minStep(), unit.data(), t.data(), dt.data(), fg);
}

TEST(OccupancyGrid, AFreshGridSamplesTheForegroundAtTheFineStep) {
  const OccupancyGrid grid(smallGrid(), unitBox());
  const float o[3] = {-3, 0.01f, 0.02f}, d[3] = {1, 0, 0};
  int64_t fg = 0;
  const float t0 = grid.rayStart(o, d);
  EXPECT_NEAR(t0, 2.5f, 1e-5f);  // where the ray enters the foreground cube
  const int64_t n = marchCount(grid, o, d, t0, 100000, &fg);
  // One sample per fine step across the unit cube, then a few through the outer cascade.
  EXPECT_NEAR(double(fg), 1.0 / grid.minStep(), 2.0);
  EXPECT_GT(n, fg);
  std::vector<float> unit(3 * n), t(n), dt(n);
  EXPECT_EQ(grid.march(o, d, t0, n, grid.minStep(), unit.data(), t.data(), dt.data()), n);
  for (int64_t i = 1; i < n; ++i) EXPECT_GT(t[i], t[i - 1]);
  EXPECT_FLOAT_EQ(dt[0], grid.minStep());
  // A ray that misses every cascade has no samples.
  const float away[3] = {0, 0, 1};
  EXPECT_EQ(marchCount(grid, o, away, 0.1f, 1000), 0);
}

TEST(OccupancyGrid, AnUpdateSwitchesOffEmptyCellsAndKeepsDenseOnes) {
  OccupancyGrid grid(smallGrid(), unitBox());
  // Dense only within 0.1 of the centre (unit-cube coordinates: 0.05 around 0.5).
  const auto field = [](const float* unit, int64_t n, float* sigma) {
    for (int64_t i = 0; i < n; ++i) {
      const float r =
          std::hypot(unit[3 * i] - 0.5f, unit[3 * i + 1] - 0.5f, unit[3 * i + 2] - 0.5f);
      sigma[i] = r < 0.05f ? 1e4f : 0.f;
    }
  };
  grid.update(true, 50, field);
  EXPECT_GT(grid.occupiedShare(), 0.0);
  EXPECT_LT(grid.occupiedShare(), 0.05);
  const float o[3] = {-3, 0.01f, 0.02f}, d[3] = {1, 0, 0};
  int64_t fg = 0;
  marchCount(grid, o, d, grid.rayStart(o, d), 100000, &fg);
  // Only the cells around the centre are sampled: about 0.2 of the cube's side, within the
  // cells' size.
  EXPECT_GT(fg, 0);
  EXPECT_LT(double(fg), 0.5 / grid.minStep());
  // With nothing dense anywhere every cell goes off.
  OccupancyGrid empty(smallGrid(), unitBox());
  empty.update(true, 50,
               [](const float*, int64_t n, float* sigma) { std::fill(sigma, sigma + n, 0.f); });
  EXPECT_EQ(empty.occupiedShare(), 0.0);
  EXPECT_EQ(marchCount(empty, o, d, empty.rayStart(o, d), 1000), 0);
}

// A few small dense balls in otherwise empty space (most blocks of 8^3 cells empty): rays from
// all around through each ball take the same samples as a march cell by cell (up to where the
// skips' small overshoots end), sample each ball they cross and nothing far from every ball, so
// no occupied cell is skipped with its empty block. One ball lies in the outer cascade.
TEST(OccupancyGrid, EmptyBlocksAreSkippedWithoutMissingAnOccupiedCell) {
  TrainerConfig c = smallGrid();
  c.occupancy_resolution = 32;  // 4 blocks per side
  OccupancyGrid grid(c, unitBox()), cell_by_cell(c, unitBox());
  cell_by_cell.setBlockSkipping(false);
  // Ball centres in unit-cube coordinates; the last lies in the outer cascade (world x 0.83).
  const std::vector<Eigen::Vector3f> balls = {
      {0.3f, 0.3f, 0.3f}, {0.7f, 0.35f, 0.6f}, {0.5f, 0.7f, 0.4f}, {0.85f, 0.5f, 0.5f}};
  // 0.08 m of world across, about 2.5 cells; light enough (optical depth about 5 along a
  // chord) that the march does not stop inside.
  const float radius = 0.02f;
  const auto nearest = [&](const float* u) {
    float best = 1e9f;
    for (const Eigen::Vector3f& b : balls)
      best = std::min(best, (Eigen::Map<const Eigen::Vector3f>(u) - b).norm());
    return best;
  };
  const auto field = [&](const float* unit, int64_t n, float* sigma) {
    for (int64_t i = 0; i < n; ++i) sigma[i] = nearest(&unit[3 * i]) < radius ? 100.f : 0.f;
  };
  grid.update(true, 50, field);
  cell_by_cell.update(true, 50, field);
  const float cell_diagonal = std::sqrt(3.f) * 0.5f / 32;  // in unit coordinates, foreground
  struct Samples {
    std::vector<float> unit = std::vector<float>(3 * 4096), t = std::vector<float>(4096),
                       dt = std::vector<float>(4096);
    int64_t n = 0;
  };
  const auto march = [](const OccupancyGrid& g, const float* o, const float* d) {
    Samples s;
    s.n =
        g.march(o, d, g.rayStart(o, d), 4096, g.minStep(), s.unit.data(), s.t.data(), s.dt.data());
    return s;
  };
  std::mt19937 rng(3);
  std::normal_distribution<float> normal;
  int64_t total = 0, total_cell_by_cell = 0;
  for (size_t k = 0; k < balls.size(); ++k) {
    // The ball's centre in the world (the foreground cube maps linearly: u = 0.5 + 0.5 x; the
    // outer ball lies on the x axis at 0.833).
    const Eigen::Vector3f centre = k + 1 < balls.size()
                                       ? Eigen::Vector3f((balls[k].array() - 0.5f) * 2.f)
                                       : Eigen::Vector3f(0.8333f, 0, 0);
    for (int ray = 0; ray < 20; ++ray) {
      const Eigen::Vector3f d =
          k + 1 < balls.size()
              ? Eigen::Vector3f(normal(rng), normal(rng), normal(rng)).normalized()
              : Eigen::Vector3f(1, 0.01f * normal(rng), 0.01f * normal(rng)).normalized();
      const Eigen::Vector3f o = centre - 3.f * d;
      const Samples s = march(grid, o.data(), d.data()),
                    ref = march(cell_by_cell, o.data(), d.data());
      EXPECT_NEAR(double(s.n), double(ref.n), 1.0) << "ball " << k << ", ray " << ray;
      total += s.n;
      total_cell_by_cell += ref.n;
      // Samples on the foreground's balls (the outer one's cells are coarse: only the
      // comparison above).
      int64_t on_ball = 0;
      for (int64_t i = 0; i < s.n; ++i) {
        const float* u = &s.unit[3 * i];
        if (!OccupancyGrid::inForeground(u)) continue;
        EXPECT_LT(nearest(u), radius + cell_diagonal) << "ball " << k << ", ray " << ray;
        on_ball += (Eigen::Map<const Eigen::Vector3f>(u) - balls[k]).norm() < radius;
      }
      if (k + 1 < balls.size()) {
        EXPECT_GE(on_ball, 1) << "ball " << k << ", ray " << ray;
      }
    }
  }
  EXPECT_NEAR(double(total), double(total_cell_by_cell), 0.01 * double(total_cell_by_cell));
  EXPECT_GT(total, 80);
}

TEST(OccupancyGrid, DuringTheWarmUpNothingIsSkipped) {
  TrainerConfig c = smallGrid();
  c.occupancy_warmup_fraction = 0.5;
  OccupancyGrid grid(c, unitBox());
  grid.update(true, 10,
              [](const float*, int64_t n, float* sigma) { std::fill(sigma, sigma + n, 0.f); });
  EXPECT_EQ(grid.occupiedShare(), 1.0);
}

std::vector<Eigen::Isometry3d> threeCameras() {
  std::vector<Eigen::Isometry3d> poses;
  for (int f = 0; f < 3; ++f) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = Eigen::AngleAxisd(0.7 * f, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    T.translation() = Eigen::Vector3d(0.3 * f, -0.2, 0.5);
    poses.push_back(T);
  }
  return poses;
}

TEST(FrameCorrections, GainsFollowTheirGradientsAndKeepAZeroMean) {
  FrameCorrections c(threeCameras());
  ASSERT_EQ(c.frames(), 3u);
  // Rays of frame 0 want a brighter red; rays of frame 2 a darker red.
  const int frame[2] = {0, 2};
  const double grad[6] = {-1, 0, 0, 1, 0, 0};
  double mean_abs = 0;
  for (int step = 1; step <= 20; ++step)
    mean_abs = c.updateExposure(frame, grad, 2, AdamConfig{}, 1e-2, step);
  EXPECT_GT(c.logGains(0)[0], 0.05f);
  EXPECT_LT(c.logGains(2)[0], -0.05f);
  for (int a = 0; a < 3; ++a)
    EXPECT_NEAR(c.logGains(0)[a] + c.logGains(1)[a] + c.logGains(2)[a], 0.f, 1e-6f);
  EXPECT_GT(mean_abs, 0.0);
  // The poses did not move.
  for (size_t f = 0; f < 3; ++f) EXPECT_TRUE(c.pose(f).isApprox(threeCameras()[f].cast<float>()));
}

TEST(FrameCorrections, PoseCorrectionsCannotMoveTheWholeScan) {
  const auto given = threeCameras();
  FrameCorrections c(given);
  // Every frame is pushed along its own camera x: a common motion the loss cannot see, plus
  // more on frame 1.
  const int frame[3] = {0, 1, 2};
  const double grad[18] = {0, 0, 0, -1, 0, 0,  //
                           0, 0, 0, -3, 0, 0,  //
                           0, 0, 0, -1, 0, 0};
  FrameCorrections::PoseStats stats;
  for (int step = 1; step <= 10; ++step)
    stats = c.updatePoses(frame, grad, 3, AdamConfig{}, 1e-3, step);
  EXPECT_GT(stats.mean_translation_m, 0.0);
  // The mean correction, in the base frame, is zero.
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (size_t f = 0; f < 3; ++f)
    mean += given[f].linear() * Eigen::Vector3f(c.poseCorrection(f) + 3).cast<double>();
  EXPECT_LT(mean.norm(), 1e-6);
  // The refined pose is the given one with its correction applied.
  for (size_t f = 0; f < 3; ++f) {
    const Eigen::Vector3d v = Eigen::Vector3f(c.poseCorrection(f) + 3).cast<double>();
    EXPECT_TRUE(c.pose(f).translation().cast<double>().isApprox(
        given[f].translation() + given[f].linear() * v, 1e-5))
        << f;
  }
  // The gains did not move.
  for (size_t f = 0; f < 3; ++f) EXPECT_EQ(c.logGains(f)[0], 0.f);
}

TEST(DenseAdam, ABufferUpdatedInSegmentsEqualsSeparateStates) {
  std::vector<float> joint(9, 0.5f), a(6, 0.5f), b(3, 0.5f);
  const std::vector<float> g = {0.1f, -0.2f, 0.3f, 0.f, 1.f, -1.f, 2.f, -0.5f, 0.25f};
  DenseAdam one(9), first(6), second(3);
  for (int step = 1; step <= 5; ++step) {
    one.update(joint.data(), g.data(), 6, AdamConfig{}, 1e-2, step, 0);
    one.update(joint.data() + 6, g.data() + 6, 3, AdamConfig{}, 3e-3, step, 6);
    first.update(a.data(), g.data(), 6, AdamConfig{}, 1e-2, step);
    second.update(b.data(), g.data() + 6, 3, AdamConfig{}, 3e-3, step);
  }
  for (int i = 0; i < 6; ++i) EXPECT_EQ(joint[i], a[i]) << i;
  for (int i = 0; i < 3; ++i) EXPECT_EQ(joint[6 + i], b[i]) << i;
  EXPECT_THROW(one.update(joint.data(), g.data(), 4, AdamConfig{}, 1e-2, 6, 6), std::out_of_range);
}

TEST(EnvironmentMap, BilinearWeightsCoverEveryDirectionAndStartGrey) {
  EnvironmentMap map;
  for (const Eigen::Vector3f& d :
       {Eigen::Vector3f(1, 0, 0), Eigen::Vector3f(0, 0, 1), Eigen::Vector3f(0, 0, -1),
        Eigen::Vector3f(-1, -1e-7f, 0), Eigen::Vector3f(0.3f, -0.4f, 0.866f)}) {
    int32_t index[4];
    float weight[4], rgb[3], slope[3];
    EnvironmentMap::texels(d.normalized().data(), index, weight);
    float sum = 0;
    for (int k = 0; k < 4; ++k) {
      EXPECT_GE(index[k], 0);
      EXPECT_LT(index[k], EnvironmentMap::kWidth * EnvironmentMap::kHeight);
      EXPECT_GE(weight[k], 0.f);
      sum += weight[k];
    }
    EXPECT_NEAR(sum, 1.f, 1e-6f);
    map.colour(index, weight, rgb, slope);
    for (int a = 0; a < 3; ++a) {
      EXPECT_FLOAT_EQ(rgb[a], 0.5f);
      EXPECT_FLOAT_EQ(slope[a], 0.25f);
    }
  }
}

}  // namespace
}  // namespace ngpmpc::recon::cpu
