#pragma once
// The settings of the extraction (density grid to mesh and ESDF), and their one table of
// parameters (name, flag, unit, range, meaning): `ngpmpc reconstruct`'s flags, report.json's
// "extraction" block, the server's job options' ranges and the sweeps' overrides all come from
// extractionParameters(). The member initialisers below are the defaults. Why each default is
// what it is, with the figures that chose it: docs/notes/extraction-defaults.md.

#include <span>

#include "ngpmpc/common/parameters.h"

namespace ngpmpc::recon {

/// Where the surface is taken from.
enum class SurfaceSource {
  /// Free space is what some training camera sees through: per camera, a depth map of where
  /// the transmittance through the density grid falls to `surface_transmittance`; a voxel is
  /// free when it lies in front of that depth for at least `carve_views` cameras, and solid
  /// otherwise (unobserved space and the inside of objects included).
  kDepth,
  /// Free space is where the density is below `density_threshold`, with a visibility pass that
  /// makes space no camera saw (through the mesh of that threshold) solid, then the rules below.
  kDensity,
};

/// When the rules that assume a table under the workspace apply (kDensity): the table plane,
/// roof fill down to it, the speck rule's exemption of parts that reach the grid's bottom face
/// and the workspace floor.
enum class TableRules {
  kOn,       ///< always: the workspace's bottom face stands on a table (ngpmpc's own scans)
  kIfFound,  ///< only when fitTablePlane finds a plane; otherwise none of them
  kOff,      ///< never (an object scan with no table)
};

/// Which plane the table rules take as the table's top (kDensity, with TableRules::kOn).
enum class TablePlaneSource {
  kFit,         ///< the plane fitted to the density (fitTablePlane), where one is found
  kFitOrFloor,  ///< the fitted plane where found, else the workspace's bottom face
  kFloor,       ///< the workspace's bottom face (the scene format puts it on the table top)
};

struct ExtractionOptions {
  double mesh_voxel_m = 0.002;  ///< density sampling for marching cubes
  SurfaceSource surface = SurfaceSource::kDensity;
  double surface_transmittance = 0.5;  ///< kDepth: the surface is where a ray's T falls to this
  double depth_map_scale = 0.5;        ///< depth-map resolution, share of the camera's
  /// A voxel is carved free when this many cameras see past it (kDepth; floater carving).
  int carve_views = 3;
  /// kDepth: below 1, fusion instead of carving: the voxel's value is this quantile of the
  /// signed distances ahead of the surface (truncated at `fusion_truncation_m`) over the cameras
  /// that see it or see a surface less than that far in front of it.
  double fusion_quantile = 1.0;
  double fusion_truncation_m = 0.008;
  /// kDepth: within this distance in front of the carved surface the density threshold
  /// decides (0: the carved surface alone).
  double density_band_m = 0.0;
  /// kDensity: the surface density (1/m); kDepth: hidden space below it is free when
  /// `unobserved_free`.
  double density_threshold = 50.0;
  /// kDensity: dense voxels that `carve_views` cameras see more than `floater_margin_m` past
  /// (depth maps at `surface_transmittance`) are free: haze and floaters the rays went through.
  bool carve_floaters = true;
  double floater_margin_m = 0.008;
  /// kDensity: solid parts smaller than this (m^3) that do not reach the grid's bottom face are
  /// freed (objects rest on the table, which fills the grid's bottom). 0: off.
  double min_component_m3 = 2e-6;
  /// kDensity: a solid voxel with no density of at least `haze_peak_density` within
  /// `haze_radius_m` (a cube) is haze and freed: a seen surface is a steep rise of density,
  /// haze a low plateau. What lies behind surfaces stays occupied by the visibility rule. 0: off.
  double haze_peak_density = 120;
  double haze_radius_m = 0.02;
  /// kDensity: the table's top as a plane fitted to the density (fitTablePlane). A column that
  /// is free at `table_layer_m` above the plane and reaches `table_layer_peak_density` nowhere
  /// from 3 mm above the plane up holds only the table and haze: its surface is put on the
  /// plane. Under the plane is solid in every column. 0: off.
  double table_layer_m = 0.015;
  double table_layer_peak_density = 120;
  /// A table-only column is flattened only when every column within this distance holds only
  /// the table too: the weak lowest walls of objects lie next to columns that hold them.
  /// 0: every table-only column. 2 mm (one column at the 2 mm mesh voxel) with kFloor.
  double table_layer_clearance_m = 0.002;
  /// The plane the table layer is flattened onto. Only with TableRules::kOn (the workspace is
  /// known to stand on the table) does the workspace's bottom face stand in for the fit;
  /// otherwise the fit alone. kFloor with a 2 mm clearance on the generator's tuning seeds 1-8
  /// (docs/SCENE_GENERATOR.md, "Tuning record"): the fitted plane sits over the true top.
  TablePlaneSource table_plane = TablePlaneSource::kFloor;
  /// kDensity: under a solid voxel (a roof, 3 mm or more above the table plane or, with no
  /// plane found, the workspace's bottom), every voxel of the same column down to the table
  /// whose density reaches this (1/m) is solid: an object's unseen inside. 0: off. 5/m on the
  /// generator's tuning seeds 1-8 (docs/SCENE_GENERATOR.md): 7/m left 0.57 points more
  /// collision for 0.02 points less misclassification.
  double roof_fill_density = 5;
  /// Space below the workspace's bottom face is solid, with the surface on that face where
  /// nothing nearer lies: the workspace stands on the table, so what is under its floor is the
  /// table even where the table has too little texture to carry density. Fail-safe (it only
  /// makes space solid); off for data whose workspace does not stand on a support. On by the
  /// tuning set: docs/SCENE_GENERATOR.md, "Tuning record".
  bool workspace_floor = true;
  /// The ESDF's zero level lies this far inside the mesh (m; the ESDF is the signed distance to
  /// the mesh plus this), for a density surface biased outward. Negative values grow the
  /// obstacles (a safety margin). The mesh itself is not moved. 0 on the generator's tuning
  /// seeds 1-8 (docs/SCENE_GENERATOR.md, "Tuning record"): 0.5 mm left 1.33 points more
  /// collision for 0.09 less misclassification and the same mean L1, and on fields made from
  /// the ground truth it alone left 4.0 points of collision.
  double surface_offset_m = 0;
  bool unobserved_free = false;  ///< space no camera saw is occupied unless this is set
  /// `reconstruct` turns kOn into kIfFound for data not known to stand on a table (a workspace
  /// found automatically, or data with no metric scale).
  TableRules table_rules = TableRules::kOn;
  double margin_m = 0.02;  ///< density grid beyond the ESDF grid and workspace
};

/// The table of every member above.
std::span<const Parameter<ExtractionOptions>> extractionParameters();

/// Throws std::invalid_argument naming each parameter outside its range.
void validate(const ExtractionOptions& options);

}  // namespace ngpmpc::recon
