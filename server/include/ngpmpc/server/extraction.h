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

/// Where the surface is taken from.
enum class SurfaceSource {
  /// Free space is what some training camera sees through: per camera, a depth map of where
  /// the transmittance through the density grid falls to `surface_transmittance`; a voxel is
  /// free when it lies in front of that depth for at least one camera, and solid otherwise
  /// (unobserved space and the inside of objects included). Faint haze does not stop a ray, so
  /// it does not become an obstacle, and under-dense insides stay solid.
  kDepth,
  /// Free space is where the density is below `density_threshold`, with a visibility pass that
  /// makes space no camera saw (through the mesh of that threshold) solid.
  kDensity,
};

struct ExtractionOptions {
  double mesh_voxel_m = 0.002;                      ///< density sampling for marching cubes
  SurfaceSource surface = SurfaceSource::kDensity;  ///< by ngp_threshold_sweep (docs/RESULTS.md)
  double surface_transmittance = 0.5;  ///< kDepth: the surface is where a ray's T falls to this
  double depth_map_scale = 0.5;        ///< kDepth: depth-map resolution, share of the camera's
  /// kDepth: a voxel is free when this many cameras see past it. One camera is enough in
  /// principle; more keep one camera's pose error or a ray slipping past an edge from carving.
  int carve_views = 3;
  /// kDepth: below 1, fusion instead of carving: the voxel's value is this quantile of the
  /// signed distances ahead of the surface (truncated at `fusion_truncation_m`) over the cameras
  /// that see it or see a surface less than that far in front of it.
  double fusion_quantile = 1.0;
  double fusion_truncation_m = 0.008;
  /// kDepth: within this distance in front of the carved surface the density threshold
  /// decides (0: the carved surface alone).
  double density_band_m = 0.0;
  double density_threshold = 30.0;  ///< kDensity: surface density (1/m); kDepth: hidden space below
                                    ///< it is free when `unobserved_free` (by ngp_threshold_sweep)
  /// kDensity: dense voxels that `carve_views` cameras see more than `floater_margin_m` past
  /// (depth maps at `surface_transmittance`) are free: haze and floaters the rays went through.
  /// On by ngp_threshold_sweep with Table II (docs/RESULTS.md): the floaters it frees in the
  /// arm's way are most of what kept the controller from its goals.
  bool carve_floaters = true;
  double floater_margin_m = 0.008;
  /// kDensity: solid parts smaller than this (m^3) that do not reach the grid's bottom face are
  /// freed: specks of density in the air (objects rest on the table, and the table fills the
  /// grid's bottom, which lies below the table top by `margin_m`). 0: off. 2 cm^3 by
  /// ngp_threshold_sweep with Table II (docs/RESULTS.md).
  double min_component_m3 = 2e-6;
  /// kDensity: a solid voxel with no density of at least `haze_peak_density` within
  /// `haze_radius_m` (a cube) is haze and freed: a surface the cameras saw is a steep rise of
  /// density, haze a low plateau (beside the robot's base, seen only at grazing angles, it fills
  /// the space where the arm reaches). What lies behind surfaces stays occupied by the
  /// visibility rule. 0: off. 120/m within 2 cm by ngp_threshold_sweep with Table II
  /// (docs/RESULTS.md): the objects of tabletop-1 peak at 1000-4800/m (their weakest layers
  /// at 200-490/m, one of the soup can at 65/m, kept by the layers within 2 cm of it), the haze
  /// beside the base at 50-180/m.
  double haze_peak_density = 120;
  double haze_radius_m = 0.02;
  bool unobserved_free = false;  ///< space no camera saw is occupied unless this is set
  double margin_m = 0.02;        ///< density grid beyond the ESDF grid and workspace
};

struct ExtractionResult {
  Mesh mesh;
  DenseGrid occupancy;  ///< the signed field on the density grid: negative is solid
  DenseGrid esdf;
  int64_t unobserved_voxels = 0;  ///< voxels below the density threshold that no camera saw
  int64_t density_voxels = 0;
  int64_t floater_voxels = 0;  ///< dense voxels freed by `carve_floaters`
  int64_t speck_voxels = 0;    ///< voxels freed by `min_component_m3`
  int64_t haze_voxels = 0;     ///< voxels freed by `haze_peak_density`
  double open_edge_share = 0;  ///< of the mesh edges inside the workspace
  double seconds_density = 0, seconds_mesh = 0, seconds_visibility = 0, seconds_esdf = 0,
         seconds_floaters = 0;
};

/// The depth maps of SurfaceSource::kDepth: for each pose, a pinhole camera of `camera`'s
/// field of view at `scale` of its resolution; each pixel holds the distance from the camera
/// centre along its ray to where the transmittance through `density` (1/m, trilinear) falls to
/// `transmittance`, or +infinity where the ray leaves the grid first.
struct DepthMaps {
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  std::vector<std::vector<float>> range_m;  ///< per pose, row-major
};
DepthMaps renderDepthMaps(const DenseGrid& density, const CameraIntrinsics& camera,
                          const std::vector<Eigen::Isometry3d>& camera_poses, double scale,
                          double transmittance);

/// Density of the trained field on a grid (parallel, with a progress bar).
DenseGrid sampleDensity(const RadianceFieldTrainer& field, const GridSpec& spec);

/// The iso-surface of `field` (negative inside) at 0 through OpenVDB.
Mesh marchingCubes(const DenseGrid& field);

/// Share of the mesh's edges, with their midpoint inside `box`, that only one triangle uses.
double openEdgeShare(const Mesh& mesh, const Eigen::AlignedBox3d& box);

/// Mesh and ESDF from a density grid already sampled (1/m, covering the workspace and
/// `esdf_spec` with a margin): the chain after sampleDensity().
ExtractionResult extractFromDensity(DenseGrid density, const CameraIntrinsics& camera,
                                    const std::vector<Eigen::Isometry3d>& camera_poses,
                                    const GridSpec& esdf_spec, const Eigen::AlignedBox3d& workspace,
                                    const ExtractionOptions& options);

/// The grid extractGeometry() samples the density on.
GridSpec densityGridSpec(const GridSpec& esdf_spec, const Eigen::AlignedBox3d& workspace,
                         const ExtractionOptions& options);

/// The whole chain on the ESDF grid `esdf_spec`.
ExtractionResult extractGeometry(const RadianceFieldTrainer& field, const CameraIntrinsics& camera,
                                 const std::vector<Eigen::Isometry3d>& camera_poses,
                                 const GridSpec& esdf_spec, const Eigen::AlignedBox3d& workspace,
                                 const ExtractionOptions& options);

}  // namespace ngpmpc::server
