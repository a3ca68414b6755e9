#pragma once
// From a trained radiance field to geometry: density on a grid, marching cubes (OpenVDB
// volumeToMesh), visibility from the training cameras, and the ESDF (exact distance to the mesh
// by Embree closest-point queries, sign from the density field).

#include <Eigen/Geometry>
#include <filesystem>
#include <vector>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/common/dense_grid.h"

namespace ngpmpc::server {

class RadianceFieldTrainer;

struct Mesh {
  std::vector<Eigen::Vector3f> vertices;
  std::vector<Eigen::Vector3i> triangles;
};

/// Binary little-endian PLY with float vertices and int triangle indices.
void writePly(const std::filesystem::path& path, const Mesh& mesh);

struct ExtractionOptions {
  double mesh_voxel_m = 0.002;  ///< density sampling for marching cubes
  double density_threshold =
      30.0;                      ///< surface density (1/m): above is solid (by ngp_threshold_sweep)
  bool unobserved_free = false;  ///< space no camera saw is occupied unless this is set
  double margin_m = 0.02;        ///< density grid beyond the ESDF grid and workspace
};

struct ExtractionResult {
  Mesh mesh;
  DenseGrid occupancy;  ///< the signed field on the density grid: negative is solid
  DenseGrid esdf;
  int64_t unobserved_voxels = 0;  ///< density-free voxels no camera saw
  int64_t density_voxels = 0;
  double open_edge_share = 0;  ///< of the mesh edges inside the workspace
  double seconds_density = 0, seconds_mesh = 0, seconds_visibility = 0, seconds_esdf = 0;
};

/// Density of the trained field on a grid (parallel, with a progress bar).
DenseGrid sampleDensity(const RadianceFieldTrainer& field, const GridSpec& spec);

/// The iso-surface of `field` (negative inside) at 0 through OpenVDB.
Mesh marchingCubes(const DenseGrid& field);

/// Share of the mesh's edges, with their midpoint inside `box`, that only one triangle uses.
double openEdgeShare(const Mesh& mesh, const Eigen::AlignedBox3d& box);

/// The whole chain on the ESDF grid `esdf_spec`.
ExtractionResult extractGeometry(const RadianceFieldTrainer& field, const CameraIntrinsics& camera,
                                 const std::vector<Eigen::Isometry3d>& camera_poses,
                                 const GridSpec& esdf_spec, const Eigen::AlignedBox3d& workspace,
                                 const ExtractionOptions& options);

}  // namespace ngpmpc::server
