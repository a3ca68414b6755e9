// Stage "floaters" (ExtractionOptions::carve_floaters): dense voxels that the training cameras
// see well past are haze or floaters that their rays went through, and are freed.
#include "extraction/stages.h"

namespace ngpmpc::recon::extraction {

int64_t carveFloaters(DenseGrid& field_grid, const DenseGrid& density,
                      const CameraIntrinsics& camera, const std::vector<Eigen::Isometry3d>& poses,
                      const std::vector<Eigen::Isometry3f>& T_cam_base,
                      const std::vector<Eigen::Vector3f>& centres, const ExtractionOptions& o) {
  // Near the depth surfaces the density decides.
  const DepthMaps maps =
      renderDepthMaps(density, camera, poses, o.depth_map_scale, o.surface_transmittance);
  const SurfaceDistances ahead(maps, T_cam_base, centres, float(o.mesh_voxel_m), o);
  const float margin = float(o.floater_margin_m / o.mesh_voxel_m);
  return visitVoxels(density.spec(), ahead, "floaters", [&](int i, int j, int k, auto distance) {
    float& f = field_grid.at(i, j, k);
    if (f >= 0) return false;
    const float a = distance() - margin;
    if (a <= 0) return false;
    f = std::min(a, kFieldClamp);
    return true;
  });
}

}  // namespace ngpmpc::recon::extraction
