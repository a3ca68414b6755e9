#include "ngpmpc/recon/extraction_options.h"

#include <array>

namespace ngpmpc::recon {
namespace {

using P = Parameter<ExtractionOptions>;
using O = ExtractionOptions;

const std::array<P, 24> kParameters = {{
    {"mesh_voxel_m", "--mesh-voxel", "m", 0.0005, 0.05, "density sampling for marching cubes",
     &O::mesh_voxel_m},
    {"surface", "--surface", "", 0, 0,
     "where the surface comes from: depth (the training cameras' depth maps carve free space) | "
     "density (a density threshold)",
     ChoiceMember<O>{
         [](const O& o) { return o.surface == SurfaceSource::kDepth ? 0 : 1; },
         [](O& o, int v) { o.surface = v == 0 ? SurfaceSource::kDepth : SurfaceSource::kDensity; },
         {"depth", "density"}}},
    {"surface_transmittance", "--surface-transmittance", "", 0.01, 0.99,
     "depth surface and floater carving: where a ray's transmittance falls to this",
     &O::surface_transmittance},
    {"depth_map_scale", "--depth-map-scale", "", 0.05, 1.0,
     "depth maps' resolution as a share of the camera's", &O::depth_map_scale},
    {"carve_views", "--carve-views", "", 1, 16,
     "cameras that must see past a voxel for it to be carved free", &O::carve_views},
    {"fusion_quantile", "--fusion-quantile", "", 0.01, 1.0,
     "depth surface: below 1, the quantile of the cameras' truncated distances ahead of their "
     "surfaces instead of carving",
     &O::fusion_quantile},
    {"fusion_truncation_m", "--fusion-truncation", "m", 0.0005, 0.05,
     "depth surface with fusion: truncation of the distances ahead of the surfaces",
     &O::fusion_truncation_m},
    {"density_band_m", "--density-band", "m", 0.0, 0.05,
     "depth surface: within this distance in front of the carved surface the density threshold "
     "decides (0: the carved surface alone)",
     &O::density_band_m},
    {"density_threshold", "--density-threshold", "1/m", 1e-3, 1e7,
     "density surface: surface density; depth surface with --unobserved free: hidden space "
     "below it is free",
     &O::density_threshold},
    {"carve_floaters", "--carve-floaters", "", 0, 0,
     "density surface: free the dense voxels that --carve-views cameras see more than "
     "--floater-margin past (depth maps at --surface-transmittance)",
     &O::carve_floaters},
    {"floater_margin_m", "--floater-margin", "m", 0.0, 0.05,
     "density surface: floater carving stops this far in front of the depth surfaces",
     &O::floater_margin_m},
    {"min_component_m3", "--min-component", "m^3", 0.0, 1e-3,
     "density surface: solid parts smaller than this that do not reach the grid's bottom are "
     "freed (0: off)",
     &O::min_component_m3},
    {"haze_peak_density", "--haze-peak", "1/m", 0.0, 1e6,
     "density surface: solid voxels with no density of at least this within --haze-radius are "
     "haze and freed (0: off)",
     &O::haze_peak_density},
    {"haze_radius_m", "--haze-radius", "m", 0.0, 0.05,
     "density surface: how far the haze rule looks for a surface's peak", &O::haze_radius_m},
    {"table_layer_m", "--table-layer", "m", 0.0, 0.05,
     "density surface: in columns with only the table and haze, the layer this high over the "
     "fitted table plane is freed and the surface put on the plane (0: off)",
     &O::table_layer_m},
    {"table_layer_peak_density", "--table-peak", "1/m", 0.0, 1e6,
     "density surface: a column with a density of this from 3 mm over the table plane up holds "
     "an object, and keeps its own surface",
     &O::table_layer_peak_density},
    {"table_layer_clearance_m", "--table-clearance", "m", 0.0, 0.05,
     "density surface: a table-only column is flattened only when every column this near holds "
     "only the table too (0: every one)",
     &O::table_layer_clearance_m},
    {"table_plane", "--table-plane", "", 0, 0,
     "density surface, with --table-rules on: the table top the table layer is put on: fit (the "
     "plane fitted to the density, where found) | fit_or_floor (else the workspace's bottom "
     "face) | floor (the workspace's bottom face)",
     ChoiceMember<O>{[](const O& o) { return int(o.table_plane); },
                     [](O& o, int v) { o.table_plane = TablePlaneSource(v); },
                     {"fit", "fit_or_floor", "floor"}}},
    {"roof_fill_density", "--roof-fill", "1/m", 0.0, 1e6,
     "density surface: under a solid roof, voxels of the same column down to the table with at "
     "least this density are solid: an object's unseen inside (0: off)",
     &O::roof_fill_density},
    {"workspace_floor", "--workspace-floor", "", 0, 0,
     "space below the workspace's bottom face is solid (the workspace stands on the table)",
     &O::workspace_floor},
    {"surface_offset_m", "--surface-offset", "m", -0.01, 0.005,
     "the ESDF's zero level lies this far inside the mesh (for a density surface biased "
     "outward); negative grows the obstacles",
     &O::surface_offset_m},
    {"unobserved", "--unobserved", "", 0, 0, "space no camera saw: occupied | free",
     ChoiceMember<O>{[](const O& o) { return o.unobserved_free ? 1 : 0; },
                     [](O& o, int v) { o.unobserved_free = v == 1; },
                     {"occupied", "free"}}},
    {"table_rules", "--table-rules", "", 0, 0,
     "density surface: the rules that assume a table under the workspace (table plane, roof "
     "fill, bottom-face specks, workspace floor): on | if_found (only when a table plane is "
     "found) | off",
     ChoiceMember<O>{[](const O& o) { return int(o.table_rules); },
                     [](O& o, int v) { o.table_rules = TableRules(v); },
                     {"on", "if_found", "off"}}},
    {"margin_m", "--density-margin", "m", 0.0, 0.5,
     "the density grid reaches this far beyond the ESDF grid and the workspace", &O::margin_m},
}};

}  // namespace

std::span<const Parameter<ExtractionOptions>> extractionParameters() { return kParameters; }

void validate(const ExtractionOptions& options) {
  requireParameters<ExtractionOptions>(kParameters, options);
}

}  // namespace ngpmpc::recon
