#pragma once
// From a trained radiance field to geometry: density on a grid, marching cubes (OpenVDB
// volumeToMesh), visibility from the training cameras, and the ESDF (exact distance to the mesh
// by Embree closest-point queries, sign from the density field).

#include <Eigen/Geometry>
#include <filesystem>
#include <string>
#include <vector>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/common/dense_grid.h"
#include "ngpmpc/common/triangle_mesh.h"
#include "ngpmpc/recon/extraction_options.h"

namespace ngpmpc::recon {

class RadianceFieldTrainer;

using Mesh = TriangleMesh;

/// The table's top as the plane z = a + b x + c y (base frame, metres).
struct TablePlane {
  bool found = false;
  double a = 0, b = 0, c = 0;
  double support = 0;  ///< share of the workspace's density columns within 2.5 mm of the plane
  double rms_m = 0;    ///< of those columns' heights about the plane
  double z(double x, double y) const { return a + b * x + c * y; }
};

/// Fits the table top to a density grid (1/m): in each column over the workspace, the height
/// of the density's peak between 2 cm below and 3 cm above the workspace's bottom (sub-voxel:
/// a parabola through a strict peak, the top edge of a plateau), where that peak reaches
/// `min_peak_density`; then the mode of those heights, and least squares over the columns near
/// it, twice within 4 mm and then within 2.5 mm (a peak on the window's edge does not count).
/// Not found when fewer than 20 % of the columns lie within 2.5 mm of the plane, or when it
/// slopes by more than 0.2.
TablePlane fitTablePlane(const DenseGrid& density, const Eigen::AlignedBox3d& workspace,
                         double min_peak_density);

/// One stage of the extraction chain as it ran: its time and what it changed in the signed field.
struct StageReport {
  std::string name;
  double seconds = 0;
  int64_t freed = 0;       ///< voxels solid before the stage and free after it
  int64_t made_solid = 0;  ///< voxels free before the stage and solid after it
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
  TablePlane table;            ///< the fitted table top (kDensity with `table_layer_m` > 0)
  int64_t table_columns = 0;   ///< columns whose surface was put on the table plane
  /// Whether the table rules used the workspace's bottom face instead of the fitted plane
  /// (ExtractionOptions::table_plane).
  bool table_from_floor = false;
  int64_t roof_voxels = 0;   ///< voxels made solid by `roof_fill_density`
  int64_t floor_voxels = 0;  ///< voxels made solid by `workspace_floor`
  /// Whether the table rules ran (ExtractionOptions::table_rules; kIfFound: a plane was found).
  bool table_rules_applied = false;
  double open_edge_share = 0;       ///< of the mesh edges inside the workspace
  std::vector<StageReport> stages;  ///< the density rules and visibility, in the order they ran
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

}  // namespace ngpmpc::recon
