#pragma once
// The CPU trainer's occupancy grid and ray marcher: cascades of res^3 cells, cascade c covering
// 2^c times the foreground cube, each cell holding the largest density seen in it (decayed at
// every update) and a bit that says whether marching samples it. Also the mapping of world
// points to the encoding's unit cube (the foreground cube linearly, the space around it
// contracted) and where each ray's samples begin.

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <vector>

#include "cpu/kernels.h"
#include "ngpmpc/recon/trainer.h"

namespace ngpmpc::recon::cpu {

class OccupancyGrid {
 public:
  /// Densities (1/m) of the field at `n` points of the unit cube (`unit`, 3 per point).
  using DensityFunction = std::function<void(const float* unit, int64_t n, float* sigma)>;

  OccupancyGrid(const TrainerConfig& config, const SceneBox& box);

  /// Refreshes the densities of chosen cells (all of them when `full`, else a random share of
  /// all cells and of the occupied ones, drawn from (seed, iteration)) at a random point in
  /// each, through `evaluate`, then sets each cell's bit. Before the warm-up share of the
  /// iterations has passed every cell stays on.
  void update(bool full, int iteration, const DensityFunction& evaluate);
  /// With false, every block stays on, so that the march goes cell by cell (for comparisons).
  void setBlockSkipping(bool on) {
    block_skipping_ = on;
    updateBlocks();
  }
  /// Share of the foreground cascade's cells that are on.
  double occupiedShare() const { return occupied_share_; }
  /// The foreground step: sqrt(3) / 1024 of the scene cube's side.
  float minStep() const { return dt0_; }

  // Encoding coordinates: the foreground cube maps to [0.25, 0.75]^3 linearly, the space
  // around it is contracted into the rest of the unit cube (mip-NeRF 360's contraction in the
  // max norm). Without it, samples of the outer cascades wrapped onto the coarse dense levels'
  // entries of the foreground and the field never became opaque (measured on the sphere scan).
  void toUnit(const float* p, float* u) const {
    float q[3], m = 0;
    for (int a = 0; a < 3; ++a) {
      q[a] = (p[a] - centre_[a]) / half0_;
      m = std::max(m, std::abs(q[a]));
    }
    const float k = m <= 1.f ? 1.f : (2.f - 1.f / m) / m;
    for (int a = 0; a < 3; ++a) u[a] = 0.5f + 0.25f * k * q[a];
  }
  // Where a ray's samples begin: the scan looks at the foreground cube from outside, so the air
  // between a camera and the cube is not modelled (it is where floaters in front of each camera
  // would grow). A ray that misses the cube starts where it passes closest to the cube's centre.
  float rayStart(const float* o, const float* d) const {
    const float near = float(config_.near_m);
    if (!config_.start_at_foreground) return near;
    float t_in, t_out;
    cubeInterval(o, d, centre_, half0_, &t_in, &t_out);
    if (t_in <= t_out && t_out > 0) return std::max(near, t_in);
    float closest = 0;
    for (int a = 0; a < 3; ++a) closest += (centre_[a] - o[a]) * d[a];
    return std::max(near, closest);
  }
  static bool inForeground(const float* u) {
    return u[0] >= 0.25f && u[0] <= 0.75f && u[1] >= 0.25f && u[1] <= 0.75f && u[2] >= 0.25f &&
           u[2] <= 0.75f;
  }

  /// The smallest cascade that holds p, `cascades` when none does.
  int cascadeOf(const float* p) const {
    const float m = std::max({std::abs(p[0] - centre_.x()), std::abs(p[1] - centre_.y()),
                              std::abs(p[2] - centre_.z())}) /
                    half0_;
    int c = 0;
    while (c < config_.cascades && m > float(1 << c)) ++c;
    return c;
  }

  int64_t cellOf(const float* p, int c) const {
    int64_t ijk[3];
    return cellOf(p, c, ijk);
  }
  /// The cell of cascade c that holds p, with its index along each axis in ijk.
  int64_t cellOf(const float* p, int c, int64_t* ijk) const {
    const float half = half_[c], cell = 2 * half / grid_;
    for (int a = 0; a < 3; ++a) {
      const float lo = centre_[a] - half;
      ijk[a] = std::clamp<int64_t>(int64_t((p[a] - lo) / cell), 0, grid_ - 1);
    }
    return ((int64_t(c) * grid_ + ijk[0]) * grid_ + ijk[1]) * grid_ + ijk[2];
  }

  /// Marches the ray o + t d from `t_start` through the cascades: a sample of step `dt_min` in
  /// each occupied foreground cell (longer ones outside it), empty cells and blocks skipped, at
  /// most `max` samples; stops once the grid's optical depth estimate passes 20. Writes unit-cube
  /// points, t and dt, and returns the count (and the foreground samples in `foreground`).
  int64_t march(const float* o, const float* d, float t_start, int64_t max, float dt_min,
                float* unit, float* t_out, float* dt_out, int64_t* foreground = nullptr) const {
    int64_t n_fg = 0;
    const float sqrt3 = 1.7320508f;
    // A camera outside the outermost cascade starts where its ray enters it.
    float t = t_start;
    {
      float t_in, t_out;
      cubeInterval(o, d, centre_, half_[config_.cascades - 1], &t_in, &t_out);
      if (t_in > t_out || t_out < t) {
        if (foreground) *foreground = 0;
        return 0;
      }
      t = std::max(t, t_in + 1e-4f * dt0_);
    }
    int64_t n = 0;
    // Optical depth estimated from the occupancy grid's densities (each cell's largest seen
    // value, so an overestimate): past this depth no sample can matter, and the march stops
    // instead of running on through solid interiors.
    constexpr float kStopDepth = 20.f;
    float tau = 0;
    for (int guard = 0; n < max && guard < 1 << 16; ++guard) {
      const float p[3] = {o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]};
      const int c = cascadeOf(p);
      if (c >= config_.cascades) break;
      int64_t ijk[3];
      const int64_t cell = cellOf(p, c, ijk);
      const float half = half_[c], cell_size = 2 * half / grid_;
      if (bits_[cell]) {
        // Outside the foreground cube the geometry only has to absorb the background's
        // appearance: about one sample per occupancy cell.
        const float lower = std::max(dt_min, cell_size * float(config_.outer_step_cells));
        const float dt = c == 0 ? dt_min
                                : std::clamp(t * float(config_.cone_angle), lower,
                                             std::max(lower, cell_size * sqrt3));
        toUnit(p, &unit[3 * n]);
        t_out[n] = t;
        dt_out[n] = dt;
        ++n;
        n_fg += c == 0;
        t += dt;
        tau += density_[cell] * dt;
        if (tau > kStopDepth) break;
      } else {
        // Skip to where the ray leaves this empty cell, or its whole block when that is empty.
        const bool block_empty = !blocks_[size_t(blockOf(c, ijk))];
        float t_exit = std::numeric_limits<float>::infinity();
        for (int a = 0; a < 3; ++a) {
          int64_t i0 = ijk[a], cells = 1;
          if (block_empty) {
            i0 = ijk[a] / kBlockCells * kBlockCells;
            cells = std::min<int64_t>(kBlockCells, grid_ - i0);
          }
          const float lo = centre_[a] - half + float(i0) * cell_size;
          if (d[a] > 1e-9f)
            t_exit = std::min(t_exit, (lo + float(cells) * cell_size - p[a]) / d[a]);
          else if (d[a] < -1e-9f)
            t_exit = std::min(t_exit, (lo - p[a]) / d[a]);
        }
        t += std::max(t_exit, 0.f) + 1e-3f * dt0_;
      }
    }
    if (foreground) *foreground = n_fg;
    return n;
  }

 private:
  // Blocks of kBlockCells^3 cells, each on when any of its cells is on (and, outside the
  // foreground cascade, when it reaches into the finer cascade's cube, whose cells this cascade
  // does not march): the march crosses an empty block in one step instead of cell by cell. As
  // the grid empties late in training the march's time had doubled; the blocks take back about
  // half of that (docs/BENCHMARKS.md).
  static constexpr int64_t kBlockCells = 8;
  int64_t blockOf(int c, const int64_t* ijk) const {
    return ((int64_t(c) * block_grid_ + ijk[0] / kBlockCells) * block_grid_ +
            ijk[1] / kBlockCells) *
               block_grid_ +
           ijk[2] / kBlockCells;
  }
  /// Sets each block from the cells' bits.
  void updateBlocks();
  /// Whether the cells [lo, hi) along each axis reach into the cube of cells [grid/4, 3 grid/4)
  /// that, in a cascade c > 0, lies inside cascade c - 1: this cascade never marches there.
  bool reachesFinerCube(const int64_t* lo, const int64_t* hi) const {
    const int64_t q = grid_ / 4;
    for (int a = 0; a < 3; ++a)
      if (lo[a] >= 3 * q || hi[a] <= q) return false;
    return true;
  }

  TrainerConfig config_;
  int64_t block_grid_ = 0;  ///< blocks per side
  bool block_skipping_ = true;
  std::vector<uint8_t> blocks_;
  int grid_;  ///< cells per side: config_.occupancy_resolution
  float dt0_, half0_;
  float half_[8];  ///< half side of cascade c: half0_ 2^c (config_.cascades <= 8)
  Eigen::Vector3f centre_;
  std::vector<float> density_;
  std::vector<uint8_t> bits_;
  std::vector<int64_t> occupied_;
  std::vector<int64_t> cells_;
  std::vector<float> unit_, sigma_;
  double occupied_share_ = 0;
};

}  // namespace ngpmpc::recon::cpu
