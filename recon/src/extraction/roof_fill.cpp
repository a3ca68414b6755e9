// Stage "roof fill" (ExtractionOptions::roof_fill_density): under a roof, the unseen inside of an
// object is solid.
#include "extraction/stages.h"

namespace ngpmpc::recon::extraction {

// ExtractionOptions::roof_fill_density. Returns the number of voxels made solid.
int64_t fillUnderRoofs(DenseGrid& field, const DenseGrid& density, const TablePlane& plane,
                       double fill_density) {
  const GridSpec& g = field.spec();
  return sumOverColumns(g, plane, [&](int i, int j, double zp) -> int64_t {
    int64_t filled = 0;
    bool roofed = false;
    for (int k = g.dims.z() - 1; k >= 0; --k) {
      const double z = g.point(i, j, k).z();
      if (z <= zp) break;  // the table: flattenTable's business
      float& f = field.at(i, j, k);
      if (f < 0) {
        roofed = roofed || z >= zp + kTableSkin;
      } else if (roofed && density.at(i, j, k) >= fill_density) {
        f = -0.5f;
        ++filled;
      }
    }
    return filled;
  });
}

}  // namespace ngpmpc::recon::extraction
