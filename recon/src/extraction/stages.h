#pragma once
// The stages of the extraction (extraction.h) that extractFromDensity() runs in order, each
// with its own file: depth maps and the distances ahead of their surfaces (depth_maps.cpp, for
// depth carving and floater carving), then the density rules: floaters, haze, table plane and
// table layer, specks, roof fill, workspace floor; the visibility of free space from the
// training cameras, and the ESDF from the final mesh. Internal to recon.

#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <vector>

#include "ngpmpc/common/progress.h"
#include "ngpmpc/recon/extraction.h"

namespace ngpmpc::recon::extraction {

using Clock = std::chrono::steady_clock;
inline double since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

constexpr float kFieldClamp = 8.f;  // |log density ratio| beyond this carries no information
constexpr int kMaxCarveViews = 16;

// How far in front of the training cameras' depth-map surfaces a point lies, in voxels (clamped
// at kFieldClamp): the `carve_views`-th largest over the cameras that see it (negative: behind
// every surface or out of every view), or with fusion a quantile of the truncated distances.
class SurfaceDistances {
 public:
  SurfaceDistances(const DepthMaps& maps, const std::vector<Eigen::Isometry3f>& T_cam_base,
                   const std::vector<Eigen::Vector3f>& centres, float voxel,
                   const ExtractionOptions& o)
      : maps_(maps),
        T_cam_base_(T_cam_base),
        centres_(centres),
        voxel_(voxel),
        views_(o.carve_views),
        fuse_(o.fusion_quantile < 1),
        quantile_(o.fusion_quantile),
        trunc_(float(o.fusion_truncation_m) / voxel) {
    if (o.carve_views < 1 || o.carve_views > kMaxCarveViews)
      throw std::invalid_argument("carve_views must be in [1, " + std::to_string(kMaxCarveViews) +
                                  "], got " + std::to_string(o.carve_views));
    if (!(o.fusion_quantile > 0 && o.fusion_quantile <= 1))
      throw std::invalid_argument("fusion_quantile must be in (0, 1], got " +
                                  std::to_string(o.fusion_quantile));
  }

  /// `start`: the view tried first (the last one that saw past an earlier point), updated;
  /// `obs`: scratch for fusion.
  float operator()(const Eigen::Vector3f& p, size_t* start, std::vector<float>* obs) const {
    const DepthMaps& maps = maps_;
    const float fx = float(maps.fx), fy = float(maps.fy), cx = float(maps.cx), cy = float(maps.cy);
    const float umax = float(maps.width - 1), vmax = float(maps.height - 1);
    const float jump = 4 * voxel_;
    const size_t n_views = T_cam_base_.size();
    // The `views_` largest distances ahead of the surface, in decreasing order.
    float top[kMaxCarveViews];
    std::fill(top, top + views_, -kFieldClamp);
    obs->clear();
    for (size_t m = 0; m < n_views && (fuse_ || top[views_ - 1] < kFieldClamp); ++m) {
      const size_t view = (*start + m) % n_views;
      const Eigen::Vector3f q = T_cam_base_[view] * p;
      if (q.z() <= 1e-3f) continue;
      const float u = fx * q.x() / q.z() + cx, w = fy * q.y() / q.z() + cy;
      if (!(u >= 0 && u <= umax && w >= 0 && w <= vmax)) continue;
      const int a0 = std::min(int(u), maps.width - 1), b0 = std::min(int(w), maps.height - 1);
      const int a1 = std::min(a0 + 1, maps.width - 1), b1 = std::min(b0 + 1, maps.height - 1);
      const float* D = maps.range_m[view].data();
      const float d00 = D[size_t(b0) * maps.width + a0], d01 = D[size_t(b0) * maps.width + a1];
      const float d10 = D[size_t(b1) * maps.width + a0], d11 = D[size_t(b1) * maps.width + a1];
      const float lo4 = std::min(std::min(d00, d01), std::min(d10, d11));
      const float hi4 = std::max(std::max(d00, d01), std::max(d10, d11));
      float depth = lo4;  // across a depth edge the nearer side: never carve past it
      if (hi4 - lo4 < jump) {
        const float fu = u - float(a0), fw = w - float(b0);
        depth = (1 - fw) * ((1 - fu) * d00 + fu * d01) + fw * ((1 - fu) * d10 + fu * d11);
      }
      float ahead = std::min((depth - (p - centres_[view]).norm()) / voxel_, kFieldClamp);
      if (fuse_) {
        // Far behind this camera's surface it tells nothing (occluded).
        if (ahead > -trunc_) obs->push_back(std::min(ahead, trunc_));
        continue;
      }
      if (ahead <= top[views_ - 1]) continue;
      if (ahead > 0) *start = view;
      for (int k = 0; k < views_; ++k)
        if (ahead > top[k]) std::swap(ahead, top[k]);
    }
    if (!fuse_) return top[views_ - 1];
    if (obs->empty()) return -kFieldClamp;
    const auto at = obs->begin() + long(quantile_ * double(obs->size() - 1));
    std::nth_element(obs->begin(), at, obs->end());
    return *at;
  }

 private:
  const DepthMaps& maps_;
  const std::vector<Eigen::Isometry3f>& T_cam_base_;
  const std::vector<Eigen::Vector3f>& centres_;
  float voxel_;
  int views_;
  bool fuse_;
  double quantile_;
  float trunc_;
};

// Calls `visit(i, j, k, distance)` for every voxel of `spec`, slices of i in parallel, where
// `distance()` is the voxel's distance ahead of the cameras' surfaces (computed only when
// called, with each thread's own view cache); returns how many calls returned true.
template <class Visit>
int64_t visitVoxels(const GridSpec& spec, const SurfaceDistances& ahead, const char* name,
                    Visit visit) {
  std::atomic<int64_t> count{0};
  tbb::enumerable_thread_specific<size_t> last_view(0);
  tbb::enumerable_thread_specific<std::vector<float>> observations;
  Progress progress(name, spec.dims.x(), "slices");
  tbb::parallel_for(0, spec.dims.x(), [&](int i) {
    size_t& start = last_view.local();
    std::vector<float>& obs = observations.local();
    int64_t local = 0;
    for (int j = 0; j < spec.dims.y(); ++j)
      for (int k = 0; k < spec.dims.z(); ++k) {
        auto distance = [&] { return ahead(spec.point(i, j, k).cast<float>(), &start, &obs); };
        local += visit(i, j, k, distance);
      }
    count += local;
    progress.advance();
  });
  progress.finish();
  return count.load();
}

constexpr double kTableSkin = 0.003;  // the table's own density falls off within this

// Runs `column(i, j, zp)` over the grid's columns in parallel, zp the plane's height there, and
// sums what it returns.
template <class Column>
inline int64_t sumOverColumns(const GridSpec& g, const TablePlane& plane, Column column) {
  std::atomic<int64_t> sum{0};
  tbb::parallel_for(0, g.dims.x(), [&](int i) {
    int64_t local = 0;
    for (int j = 0; j < g.dims.y(); ++j) {
      const Eigen::Vector3d p = g.point(i, j, 0);
      local += column(i, j, plane.z(p.x(), p.y()));
    }
    sum += local;
  });
  return sum.load();
}

// Runs the stages of the chain on one signed field (negative solid): each stage's time, and the
// voxels it freed and made solid, from the field's signs before and after, go to `out`.
class StageRunner {
 public:
  StageRunner(DenseGrid& field, std::vector<StageReport>& out) : field_(field), out_(out) {}
  /// Runs `stage()` (which returns a count of its own) as the stage `name`; returns that count.
  template <class Stage>
  int64_t operator()(const char* name, Stage&& stage) {
    const std::vector<float>& v = field_.values();
    solid_.resize(v.size());
    tbb::parallel_for(size_t(0), v.size(), kChunk, [&](size_t c) {
      for (size_t n = c; n < std::min(v.size(), c + kChunk); ++n) solid_[n] = v[n] < 0;
    });
    const Clock::time_point t0 = Clock::now();
    const int64_t result = stage();
    StageReport report;
    report.name = name;
    report.seconds = since(t0);
    std::atomic<int64_t> freed{0}, made{0};
    tbb::parallel_for(size_t(0), v.size(), kChunk, [&](size_t c) {
      int64_t f = 0, m = 0;
      for (size_t n = c; n < std::min(v.size(), c + kChunk); ++n) {
        const bool now = v[n] < 0;
        f += solid_[n] && !now;
        m += !solid_[n] && now;
      }
      freed += f;
      made += m;
    });
    report.freed = freed;
    report.made_solid = made;
    total_ += report.seconds;
    out_.push_back(report);
    return result;
  }
  /// The stages' time so far.
  double seconds() const { return total_; }

 private:
  static constexpr size_t kChunk = size_t(1) << 16;
  DenseGrid& field_;
  std::vector<StageReport>& out_;
  std::vector<uint8_t> solid_;
  double total_ = 0;
};

/// Floater carving (ExtractionOptions::carve_floaters): dense voxels of `field_grid` that
/// `carve_views` cameras see more than `floater_margin_m` past (depth maps of `density` at
/// `surface_transmittance`) are freed. Returns how many.
int64_t carveFloaters(DenseGrid& field_grid, const DenseGrid& density,
                      const CameraIntrinsics& camera, const std::vector<Eigen::Isometry3d>& poses,
                      const std::vector<Eigen::Isometry3f>& T_cam_base,
                      const std::vector<Eigen::Vector3f>& centres, const ExtractionOptions& o);

/// Frees the solid parts of `field` (negative) made of fewer than `min_voxels` face-connected
/// voxels that do not reach the grid's bottom face: specks of density in the air. What rests on
/// the table is connected to it, and the table fills the grid's bottom (the grid reaches below
/// the table top). Returns the number of voxels freed.
int64_t removeSpecks(DenseGrid& field, int64_t min_voxels);

/// The largest value of `v` (dims `d`, z fastest) within `r` voxels along each axis.
std::vector<float> cubeMaximum(const std::vector<float>& v, const Eigen::Vector3i& d, int r);

/// The haze rule (ExtractionOptions::haze_peak_density): solid voxels of `field_grid` with no
/// density of the peak within the radius are freed. Returns how many.
int64_t freeHaze(DenseGrid& field_grid, const DenseGrid& density, const ExtractionOptions& o);

/// Puts the surface of each table-only column of `field` (negative solid) on the plane: see
/// ExtractionOptions::table_layer_m. A column holds only the table when nothing from 3 mm over
/// `ridge` (the density's own table top, where it lies above `plane`; else `plane`) up reaches
/// `peak_density`; with `clearance_m` > 0, only those whose neighbours within that distance
/// hold only the table too are flattened. Returns the number of columns changed.
int64_t flattenTable(DenseGrid& field, const DenseGrid& density, const TablePlane& plane,
                     const TablePlane& ridge, double layer_m, double peak_density,
                     double clearance_m);

/// ExtractionOptions::workspace_floor: voxels below `floor_z` become solid, and the field
/// within kFieldClamp voxels above it no more than the distance to it (in voxels), so that
/// the surface lies on the floor where nothing nearer does. Returns the voxels made solid.
int64_t solidFloor(DenseGrid& field, double floor_z);

/// ExtractionOptions::roof_fill_density. Returns the number of voxels made solid.
int64_t fillUnderRoofs(DenseGrid& field, const DenseGrid& density, const TablePlane& plane,
                       double min_density);

/// Visibility: a free voxel of `field_grid` is observed when the segment from some camera to it
/// is inside that camera's (pinhole) image and crosses no triangle of `first`; the others are
/// made solid. Returns how many.
int64_t markUnobserved(DenseGrid& field_grid, const Mesh& first, const CameraIntrinsics& camera,
                       const std::vector<Eigen::Isometry3f>& T_cam_base,
                       const std::vector<Eigen::Vector3f>& centres, const ExtractionOptions& o);

/// The ESDF on `esdf_spec`: the exact distance to `mesh`, its sign from `field_grid` (the side
/// of the closest triangle within two density voxels of the surface), plus the surface offset.
/// Without a triangle every value is the largest float.
DenseGrid esdfFromMesh(const Mesh& mesh, const DenseGrid& field_grid, const GridSpec& esdf_spec,
                       const ExtractionOptions& o);

}  // namespace ngpmpc::recon::extraction
