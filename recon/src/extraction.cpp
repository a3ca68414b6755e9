#include "ngpmpc/recon/extraction.h"

#include <openvdb/openvdb.h>
#include <openvdb/tools/Dense.h>
#include <openvdb/tools/VolumeToMesh.h>

#include <cmath>
#include <stdexcept>
#include <unordered_map>

#include "extraction/stages.h"
#include "ngpmpc/recon/trainer.h"

namespace ngpmpc::recon {

using namespace extraction;

DenseGrid sampleDensity(const RadianceFieldTrainer& field, const GridSpec& spec) {
  DenseGrid grid(spec);
  const int nx = spec.dims.x(), ny = spec.dims.y(), nz = spec.dims.z();
  Progress progress("density grid", nx, "slices");
  tbb::parallel_for(0, nx, [&](int i) {
    std::vector<float> xyz(size_t(3) * ny * nz);
    size_t n = 0;
    for (int j = 0; j < ny; ++j)
      for (int k = 0; k < nz; ++k) {
        const Eigen::Vector3d p = spec.point(i, j, k);
        for (int a = 0; a < 3; ++a) xyz[3 * n + a] = float(p[a]);
        ++n;
      }
    field.density(xyz.data(), int64_t(n), &grid.values()[size_t(spec.index(i, 0, 0))]);
    progress.advance();
  });
  progress.finish();
  return grid;
}

Mesh marchingCubes(const DenseGrid& field) {
  static std::once_flag once;
  std::call_once(once, [] { openvdb::initialize(); });
  const GridSpec& s = field.spec();
  openvdb::CoordBBox bbox(openvdb::Coord(0, 0, 0),
                          openvdb::Coord(s.dims.x() - 1, s.dims.y() - 1, s.dims.z() - 1));
  // Our layout has z fastest, which is OpenVDB's LayoutZYX.
  openvdb::tools::Dense<const float, openvdb::tools::LayoutZYX> dense(bbox, field.values().data());
  auto grid = openvdb::FloatGrid::create(kFieldClamp);
  openvdb::math::Mat4d m = openvdb::math::Mat4d::identity();
  m.setToScale(openvdb::Vec3d(s.voxel_size_m.x(), s.voxel_size_m.y(), s.voxel_size_m.z()));
  m.setTranslation(openvdb::Vec3d(s.origin_m.x(), s.origin_m.y(), s.origin_m.z()));
  grid->setTransform(openvdb::math::Transform::createLinearTransform(m));
  // Voxels at the free-space clamp are the background and stay inactive: the grid is sparse.
  openvdb::tools::copyFromDense(dense, *grid, 1e-3f);
  std::vector<openvdb::Vec3s> points;
  std::vector<openvdb::Vec3I> tris;
  std::vector<openvdb::Vec4I> quads;
  openvdb::tools::volumeToMesh(*grid, points, tris, quads, 0.0, 0.0, true);
  Mesh mesh;
  mesh.vertices.reserve(points.size());
  for (const openvdb::Vec3s& p : points) mesh.vertices.emplace_back(p.x(), p.y(), p.z());
  mesh.triangles.reserve(tris.size() + 2 * quads.size());
  for (const openvdb::Vec3I& t : tris) mesh.triangles.emplace_back(int(t[0]), int(t[1]), int(t[2]));
  for (const openvdb::Vec4I& q : quads) {
    mesh.triangles.emplace_back(int(q[0]), int(q[1]), int(q[2]));
    mesh.triangles.emplace_back(int(q[0]), int(q[2]), int(q[3]));
  }
  return mesh;
}

double openEdgeShare(const Mesh& mesh, const Eigen::AlignedBox3d& box) {
  std::unordered_map<uint64_t, int> uses;
  uses.reserve(mesh.triangles.size() * 2);
  for (const Eigen::Vector3i& t : mesh.triangles)
    for (int e = 0; e < 3; ++e) {
      const uint64_t a = uint32_t(t[e]), b = uint32_t(t[(e + 1) % 3]);
      ++uses[a < b ? (a << 32 | b) : (b << 32 | a)];
    }
  int64_t inside = 0, open = 0;
  for (const auto& [key, n] : uses) {
    const Eigen::Vector3f mid =
        0.5f * (mesh.vertices[key >> 32] + mesh.vertices[key & 0xFFFFFFFFull]);
    if (!box.contains(mid.cast<double>())) continue;
    ++inside;
    if (n == 1) ++open;
  }
  return inside ? double(open) / double(inside) : 0.0;
}

GridSpec densityGridSpec(const GridSpec& esdf_spec, const Eigen::AlignedBox3d& workspace,
                         const ExtractionOptions& o) {
  // The workspace and the ESDF grid, with a margin.
  Eigen::AlignedBox3d box = workspace;
  box.extend(esdf_spec.origin_m);
  box.extend(
      esdf_spec.point(esdf_spec.dims.x() - 1, esdf_spec.dims.y() - 1, esdf_spec.dims.z() - 1));
  box.min().array() -= o.margin_m;
  box.max().array() += o.margin_m;
  return GridSpec::covering(box.min(), box.max(), o.mesh_voxel_m);
}

ExtractionResult extractGeometry(const RadianceFieldTrainer& field, const CameraIntrinsics& camera,
                                 const std::vector<Eigen::Isometry3d>& poses,
                                 const GridSpec& esdf_spec, const Eigen::AlignedBox3d& workspace,
                                 const ExtractionOptions& o) {
  validate(o);  // before the density is sampled
  const auto t0 = Clock::now();
  DenseGrid density = sampleDensity(field, densityGridSpec(esdf_spec, workspace, o));
  const double seconds = since(t0);
  ExtractionResult r =
      extractFromDensity(std::move(density), camera, poses, esdf_spec, workspace, o);
  r.seconds_density += seconds;
  return r;
}

ExtractionResult extractFromDensity(DenseGrid density, const CameraIntrinsics& camera,
                                    const std::vector<Eigen::Isometry3d>& poses,
                                    const GridSpec& esdf_spec, const Eigen::AlignedBox3d& workspace,
                                    const ExtractionOptions& o) {
  validate(o);  // every option, before any work
  ExtractionResult r;
  const GridSpec dspec = density.spec();
  r.density_voxels = dspec.size();
  // The field for marching cubes, negative inside; for kDensity log(threshold / density): in log
  // space the linear interpolation of marching cubes follows the steep density edge.
  const float log_thr = float(std::log(o.density_threshold));
  auto logField = [&](float sigma) {
    return std::clamp(log_thr - std::log(std::max(sigma, 1e-12f)), -kFieldClamp, kFieldClamp);
  };
  DenseGrid field_grid(dspec);
  Mesh first;
  // Both visibility rules project voxels into the training cameras.
  std::vector<Eigen::Isometry3f> T_cam_base;
  std::vector<Eigen::Vector3f> centres;
  for (const Eigen::Isometry3d& T : poses) {
    T_cam_base.push_back(T.inverse().cast<float>());
    centres.push_back(T.translation().cast<float>());
  }

  if (o.surface == SurfaceSource::kDepth) {
    auto t0 = Clock::now();
    const DepthMaps maps =
        renderDepthMaps(density, camera, poses, o.depth_map_scale, o.surface_transmittance);
    const SurfaceDistances ahead(maps, T_cam_base, centres, float(o.mesh_voxel_m), o);
    const float band = float(o.density_band_m / o.mesh_voxel_m);
    r.unobserved_voxels =
        visitVoxels(dspec, ahead, "carving", [&](int i, int j, int k, auto distance) {
          float carved = distance();
          const float sigma = density.values()[size_t(dspec.index(i, j, k))];
          // Near the carved surface, the density decides (when asked).
          if (band > 0) carved = std::max(carved - band, std::min(carved, logField(sigma)));
          const bool hidden = carved < 0 && sigma < o.density_threshold;
          if (hidden && o.unobserved_free) carved = std::max(carved, logField(sigma));
          field_grid.at(i, j, k) = carved;
          return hidden;
        });
    r.seconds_visibility = since(t0);
  } else {
    for (size_t n = 0; n < density.values().size(); ++n)
      field_grid.values()[n] = logField(density.values()[n]);
    // The density rules, one stage each (extraction/*.cpp), in this order; each is timed and
    // what it changed counted (ExtractionResult::stages).
    StageRunner stage(field_grid, r.stages);
    if (o.carve_floaters && !poses.empty())
      r.floater_voxels = stage("floaters", [&] {
        return carveFloaters(field_grid, density, camera, poses, T_cam_base, centres, o);
      });
    if (o.haze_peak_density > 0)
      r.haze_voxels = stage("haze", [&] { return freeHaze(field_grid, density, o); });
    // The table plane first: with TableRules::kIfFound it decides whether the rules that
    // assume a table run at all.
    const bool fit_table = o.table_rules != TableRules::kOff &&
                           (o.table_layer_m > 0 || o.table_rules == TableRules::kIfFound);
    if (fit_table)
      stage("table plane", [&] {
        r.table = fitTablePlane(density, workspace, o.density_threshold);
        return int64_t(0);
      });
    r.table_rules_applied = o.table_rules == TableRules::kOn ||
                            (o.table_rules == TableRules::kIfFound && r.table.found);
    if (o.min_component_m3 > 0 && r.table_rules_applied)
      r.speck_voxels = stage("specks", [&] {
        return removeSpecks(field_grid, int64_t(o.min_component_m3 / std::pow(o.mesh_voxel_m, 3)));
      });
    // The table top the rules use: the fit, or where the workspace is known to stand on the
    // table (TableRules::kOn) and TablePlaneSource says so, the workspace's bottom face.
    TablePlane top = r.table;
    const bool floor_top = o.table_rules == TableRules::kOn &&
                           (o.table_plane == TablePlaneSource::kFloor ||
                            (o.table_plane == TablePlaneSource::kFitOrFloor && !r.table.found));
    if (floor_top) {
      top = TablePlane{};
      top.a = workspace.min().z();
      top.found = true;
    }
    r.table_from_floor = floor_top;
    if (o.table_layer_m > 0 && r.table_rules_applied && top.found)
      r.table_columns = stage("table layer", [&] {
        return flattenTable(field_grid, density, top, r.table.found ? r.table : top,
                            o.table_layer_m, o.table_layer_peak_density, o.table_layer_clearance_m);
      });
    if (o.roof_fill_density > 0 && r.table_rules_applied) {
      TablePlane floor = top;
      if (!floor.found) floor.a = workspace.min().z(), floor.b = floor.c = 0;
      r.roof_voxels = stage("roof fill", [&] {
        return fillUnderRoofs(field_grid, density, floor, o.roof_fill_density);
      });
    }
    if (o.workspace_floor && r.table_rules_applied)
      r.floor_voxels =
          stage("workspace floor", [&] { return solidFloor(field_grid, workspace.min().z()); });
    r.seconds_floaters = stage.seconds();  // the density rules together
    auto t0 = Clock::now();
    first = marchingCubes(field_grid);
    r.seconds_mesh = since(t0);
    // Visibility: a density-free voxel is observed when the segment from some camera to it is
    // inside that camera's image and crosses no surface. Everything else is occupied unless the
    // caller asks otherwise: nobody looked there.
    if (!o.unobserved_free && !first.triangles.empty())
      r.unobserved_voxels = stage("visibility", [&] {
        return markUnobserved(field_grid, first, camera, T_cam_base, centres, o);
      });
    r.seconds_visibility = stage.seconds() - r.seconds_floaters;
  }

  auto t0 = Clock::now();
  r.mesh = (o.surface == SurfaceSource::kDensity && r.unobserved_voxels == 0)
               ? std::move(first)
               : marchingCubes(field_grid);
  r.seconds_mesh += since(t0);
  r.open_edge_share = openEdgeShare(r.mesh, workspace);

  // ESDF: exact distance to the final mesh, sign from the field, plus the surface offset.
  t0 = Clock::now();
  r.esdf = esdfFromMesh(r.mesh, field_grid, esdf_spec, o);
  r.seconds_esdf = since(t0);
  r.occupancy = std::move(field_grid);
  return r;
}

}  // namespace ngpmpc::recon
