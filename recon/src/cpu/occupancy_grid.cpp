#include "cpu/occupancy_grid.h"

#include <algorithm>
#include <utility>

namespace ngpmpc::recon::cpu {
namespace {
// The indices along x, y and z (z fastest) of entry `local` of an n^3 grid.
void axisIndices(int64_t local, int64_t n, int64_t* ijk) {
  ijk[0] = local / (n * n);
  ijk[1] = (local / n) % n;
  ijk[2] = local % n;
}
}  // namespace

OccupancyGrid::OccupancyGrid(const TrainerConfig& config, const SceneBox& box)
    : config_(config), grid_(config.occupancy_resolution) {
  half0_ = float(0.5 * box.side_m);
  for (int c = 0; c < 8; ++c) half_[c] = std::ldexp(half0_, c);
  centre_ = (box.min_m + Eigen::Vector3d::Constant(half0_)).cast<float>();
  dt0_ = float(std::sqrt(3.0) / 1024.0 * box.side_m);
  const int64_t cells = int64_t(config.cascades) * grid_ * grid_ * grid_;
  // Everything starts occupied, with a value that decays below the threshold within about a
  // dozen updates unless the model confirms it.
  const float thr = float(config.occupancy_opacity / dt0_);
  density_.assign(cells, 2 * thr);
  bits_.assign(cells, 1);
  block_grid_ = (grid_ + kBlockCells - 1) / kBlockCells;
  blocks_.assign(size_t(config.cascades * block_grid_ * block_grid_ * block_grid_), 1);
  occupied_.reserve(cells);
  const int64_t per_update = std::max<int64_t>(2 * config.occupancy_cells_per_update, cells);
  cells_.resize(per_update);
  unit_.resize(3 * per_update);
  sigma_.resize(per_update);
}

void OccupancyGrid::update(bool full, int iteration, const DensityFunction& evaluate) {
  const int64_t g3 = int64_t(grid_) * grid_ * grid_;
  const int64_t cells = int64_t(config_.cascades) * g3;
  Rng rng(config_.seed * 7 + uint64_t(iteration) * 1315423911ull);
  // Cells that lie inside a finer cascade are never marched in this cascade: skip them.
  auto used = [&](int64_t cell) {
    const int c = int(cell / g3);
    if (c == 0) return true;
    int64_t ijk[3], next[3];
    axisIndices(cell % g3, grid_, ijk);
    for (int a = 0; a < 3; ++a) next[a] = ijk[a] + 1;
    return !reachesFinerCube(ijk, next);
  };
  int64_t m = 0;
  if (full) {
    for (int64_t cell = 0; cell < cells; ++cell)
      if (used(cell)) cells_[m++] = cell;
  } else {
    const int64_t u = config_.occupancy_cells_per_update;
    for (int64_t i = 0; i < u; ++i) {
      const int64_t cell = int64_t(rng.next() % uint64_t(cells));
      if (used(cell)) cells_[m++] = cell;
    }
    if (!occupied_.empty())
      for (int64_t i = 0; i < u; ++i)
        cells_[m++] = occupied_[rng.next() % uint64_t(occupied_.size())];
  }
  // A random point in each chosen cell.
  for (int64_t i = 0; i < m; ++i) {
    const int64_t cell = cells_[i];
    const int c = int(cell / g3);
    int64_t ijk[3];
    axisIndices(cell % g3, grid_, ijk);
    const float half = std::ldexp(half0_, c), size = 2 * half / grid_;
    float p[3];
    for (int a = 0; a < 3; ++a) p[a] = centre_[a] - half + (float(ijk[a]) + rng.uniform()) * size;
    toUnit(p, &unit_[3 * i]);
  }
  evaluate(unit_.data(), m, sigma_.data());
  // The grid-wide passes run over the cores in fixed chunks; each cell is one chunk's, so the
  // values are the same on any thread count.
  constexpr int64_t kChunk = int64_t(1) << 16;
  const int64_t chunks = (cells + kChunk - 1) / kChunk;
  auto chunk = [&](int64_t k) {
    return std::pair<int64_t, int64_t>(k * kChunk, std::min(cells, (k + 1) * kChunk));
  };
  const float decay = float(config_.occupancy_decay);
  parallelFor(chunks, [&](int64_t k) {
    const auto [lo, hi] = chunk(k);
    for (int64_t i = lo; i < hi; ++i) density_[i] *= decay;
  });
  for (int64_t i = 0; i < m; ++i) {
    float& v = density_[cells_[i]];
    v = full ? sigma_[i] : std::max(v, sigma_[i]);
  }
  double mean = 0;
  for (int64_t i = 0; i < g3; ++i) mean += density_[i];
  mean /= double(g3);
  // A cell is skipped when one marching step through it would be clearer than the opacity
  // threshold (steps grow about twofold per cascade). The mean density caps the threshold, as in
  // instant-ngp: without the cap a field that has not yet found its surfaces empties the grid
  // and never recovers (measured: the sphere scan trained to nothing).
  const float thr = std::min(float(config_.occupancy_opacity / dt0_), float(mean));
  // While warming up nothing is skipped: a cell whose density has not moved yet would otherwise
  // fall under the mean as soon as anything else grows, and never be trained again.
  const int warm = int(config_.occupancy_warmup_fraction * config_.iterations);
  float cascade_thr[8];
  for (int c = 0; c < config_.cascades; ++c) cascade_thr[c] = std::ldexp(thr, -c);
  std::vector<int64_t> counts(size_t(chunks) + 1, 0);
  parallelFor(chunks, [&](int64_t k) {
    const auto [lo, hi] = chunk(k);
    int64_t on_cells = 0;
    for (int64_t cell = lo; cell < hi; ++cell) {
      const bool on = iteration < warm || density_[cell] > cascade_thr[cell / g3];
      bits_[cell] = on;
      on_cells += on;
    }
    counts[size_t(k) + 1] = on_cells;
  });
  for (int64_t k = 0; k < chunks; ++k) counts[size_t(k) + 1] += counts[size_t(k)];
  // The occupied cells in index order, each chunk writing its own span.
  occupied_.resize(size_t(counts[size_t(chunks)]));
  parallelFor(chunks, [&](int64_t k) {
    const auto [lo, hi] = chunk(k);
    int64_t j = counts[size_t(k)];
    for (int64_t cell = lo; cell < hi; ++cell)
      if (bits_[cell]) occupied_[size_t(j++)] = cell;
  });
  const int64_t occupied0 =
      std::lower_bound(occupied_.begin(), occupied_.end(), g3) - occupied_.begin();
  occupied_share_ = double(occupied0) / double(g3);
  updateBlocks();
}

void OccupancyGrid::updateBlocks() {
  const int64_t bg = block_grid_, per_cascade = bg * bg * bg;
  parallelFor(int64_t(config_.cascades) * per_cascade, [&](int64_t b) {
    const int c = int(b / per_cascade);
    int64_t lo[3], hi[3];
    axisIndices(b % per_cascade, bg, lo);
    for (int a = 0; a < 3; ++a) {
      lo[a] *= kBlockCells;
      hi[a] = std::min<int64_t>(lo[a] + kBlockCells, grid_);
    }
    bool on = !block_skipping_ || (c > 0 && reachesFinerCube(lo, hi));
    for (int64_t i = lo[0]; i < hi[0] && !on; ++i)
      for (int64_t j = lo[1]; j < hi[1] && !on; ++j) {
        const uint8_t* row = &bits_[size_t(((int64_t(c) * grid_ + i) * grid_ + j) * grid_)];
        for (int64_t k = lo[2]; k < hi[2]; ++k) on = on || row[k];
      }
    blocks_[size_t(b)] = on;
  });
}

}  // namespace ngpmpc::recon::cpu
