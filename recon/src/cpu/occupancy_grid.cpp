#include "cpu/occupancy_grid.h"

namespace ngpmpc::recon::cpu {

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
    const int64_t local = cell % g3;
    const int64_t ijk[3] = {local / (int64_t(grid_) * grid_), (local / grid_) % grid_,
                            local % grid_};
    const int64_t q = grid_ / 4;
    return !(ijk[0] >= q && ijk[0] < 3 * q && ijk[1] >= q && ijk[1] < 3 * q && ijk[2] >= q &&
             ijk[2] < 3 * q);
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
    const int64_t local = cell % g3;
    const int64_t ijk[3] = {local / (int64_t(grid_) * grid_), (local / grid_) % grid_,
                            local % grid_};
    const float half = std::ldexp(half0_, c), size = 2 * half / grid_;
    float p[3];
    for (int a = 0; a < 3; ++a) p[a] = centre_[a] - half + (float(ijk[a]) + rng.uniform()) * size;
    toUnit(p, &unit_[3 * i]);
  }
  evaluate(unit_.data(), m, sigma_.data());
  const float decay = float(config_.occupancy_decay);
  for (float& v : density_) v *= decay;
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
  occupied_.clear();
  int64_t occupied0 = 0;
  for (int64_t cell = 0; cell < cells; ++cell) {
    const bool on = iteration < warm || density_[cell] > std::ldexp(thr, -int(cell / g3));
    bits_[cell] = on;
    if (on) {
      occupied_.push_back(cell);
      if (cell < g3) ++occupied0;
    }
  }
  occupied_share_ = double(occupied0) / double(g3);
}

}  // namespace ngpmpc::recon::cpu
