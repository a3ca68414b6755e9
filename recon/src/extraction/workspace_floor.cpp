// Stage "workspace floor" (ExtractionOptions::workspace_floor): space under the workspace's
// bottom face is solid.
#include <algorithm>

#include "extraction/stages.h"

namespace ngpmpc::recon::extraction {

// ExtractionOptions::workspace_floor. Returns the number of voxels made solid.
int64_t solidFloor(DenseGrid& field, double floor_z) {
  const GridSpec& g = field.spec();
  const double voxel = g.voxel_size_m.z();
  int64_t made = 0;
  for (int k = 0; k < g.dims.z(); ++k) {
    // Voxels above the floor (negative below it), within the field's clamp.
    const float d = std::max(-kFieldClamp, float((g.point(0, 0, k).z() - floor_z) / voxel));
    if (d >= kFieldClamp) break;
    for (int i = 0; i < g.dims.x(); ++i)
      for (int j = 0; j < g.dims.y(); ++j) {
        float& f = field.at(i, j, k);
        if (f < d) continue;
        made += f >= 0 && d < 0;
        f = d;
      }
  }
  return made;
}

}  // namespace ngpmpc::recon::extraction
