#include <limits>

#include "extraction/stages.h"
#include "ngpmpc/common/mesh_index.h"

namespace ngpmpc::recon::extraction {

int64_t markUnobserved(DenseGrid& field_grid, const Mesh& first, const CameraIntrinsics& camera,
                       const std::vector<Eigen::Isometry3f>& T_cam_base,
                       const std::vector<Eigen::Vector3f>& centres, const ExtractionOptions& o) {
  const GridSpec dspec = field_grid.spec();
  const int nx = dspec.dims.x(), ny = dspec.dims.y(), nz = dspec.dims.z();
  const MeshIndex index(first.vertices, first.triangles);
  const float fx = float(camera.fx), fy = float(camera.fy), cx = float(camera.cx),
              cy = float(camera.cy);
  const float w = float(camera.width), h = float(camera.height);
  const float skin = float(0.5 * o.mesh_voxel_m);
  std::atomic<int64_t> unobserved{0};
  tbb::enumerable_thread_specific<size_t> last_view(0);
  Progress progress("visibility", nx, "slices");
  std::vector<uint8_t> hidden(size_t(dspec.size()), 0);
  tbb::parallel_for(0, nx, [&](int i) {
    size_t& start = last_view.local();
    int64_t local = 0;
    for (int j = 0; j < ny; ++j)
      for (int k = 0; k < nz; ++k) {
        const int64_t idx = dspec.index(i, j, k);
        if (field_grid.values()[idx] <= 0) continue;  // solid already
        const Eigen::Vector3f p = dspec.point(i, j, k).cast<float>();
        bool seen = false;
        for (size_t n = 0; n < T_cam_base.size() && !seen; ++n) {
          const size_t v = (start + n) % T_cam_base.size();
          const Eigen::Vector3f q = T_cam_base[v] * p;
          if (q.z() <= 1e-3f) continue;
          // Pinhole projection: a distorted camera sees a slightly different border, which
          // only moves the edge of the seen region by a few pixels.
          const float u = fx * q.x() / q.z() + cx, vv = fy * q.y() / q.z() + cy;
          if (u < 0 || u >= w || vv < 0 || vv >= h) continue;
          const Eigen::Vector3f to_cam = centres[v] - p;
          const float dist = to_cam.norm();
          if (index.intersect(p, to_cam / dist, skin, dist) ==
              std::numeric_limits<float>::infinity()) {
            seen = true;
            start = v;
          }
        }
        if (!seen) {
          hidden[size_t(idx)] = 1;
          ++local;
        }
      }
    unobserved += local;
    progress.advance();
  });
  progress.finish();
  for (int64_t i = 0; i < dspec.size(); ++i)
    if (hidden[size_t(i)]) field_grid.values()[size_t(i)] = -kFieldClamp;
  return unobserved.load();
}

}  // namespace ngpmpc::recon::extraction
