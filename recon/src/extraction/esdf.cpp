#include <limits>

#include "extraction/stages.h"
#include "ngpmpc/common/mesh_index.h"

namespace ngpmpc::recon::extraction {

DenseGrid esdfFromMesh(const Mesh& mesh, const DenseGrid& field_grid, const GridSpec& esdf_spec,
                       const ExtractionOptions& o) {
  DenseGrid esdf(esdf_spec);
  if (mesh.triangles.empty()) {
    // No surface anywhere: everything is free (or everything unobserved is solid, which would
    // have made a surface): distances are unbounded.
    std::fill(esdf.values().begin(), esdf.values().end(), std::numeric_limits<float>::max());
  } else {
    const MeshIndex index(mesh.vertices, mesh.triangles);
    const int nx = esdf_spec.dims.x(), ny = esdf_spec.dims.y(), nz = esdf_spec.dims.z();
    const double near_surface = 2 * o.mesh_voxel_m;
    Progress progress("esdf", nx, "slices");
    tbb::parallel_for(0, nx, [&](int i) {
      for (int j = 0; j < ny; ++j) {
        // Distance is 1-Lipschitz: the previous point's distance plus the step bounds this one's,
        // which lets the search prune everything farther (the same answer, found sooner: the
        // triangle at the least distance is never pruned, and is met in the same order).
        double bound = std::numeric_limits<double>::infinity();
        Eigen::Vector3d previous = Eigen::Vector3d::Zero();
        for (int k = 0; k < nz; ++k) {
          const Eigen::Vector3d p = esdf_spec.point(i, j, k);
          if (k > 0) bound = (bound + (p - previous).norm()) * (1 + 1e-9) + 1e-9;
          Eigen::Vector3d q;
          int tri = -1;
          const double d = index.closest(p, bound, &q, &tri);
          bound = d;
          previous = p;
          bool inside = field_grid.sample(p) < 0;
          // Within two density voxels of the surface the interpolated field and the mesh can
          // disagree about the side; the side of the closest triangle decides there (OpenVDB's
          // polygons face the positive, free side).
          if (tri >= 0 && d < near_surface && d > 1e-9) inside = (p - q).dot(index.normal(tri)) < 0;
          esdf.at(i, j, k) = float((inside ? -d : d) + o.surface_offset_m);
        }
      }
      progress.advance();
    });
    progress.finish();
  }
  return esdf;
}

}  // namespace ngpmpc::recon::extraction
