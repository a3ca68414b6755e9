#include "ngpmpc/server/extraction.h"

#include <openvdb/openvdb.h>
#include <openvdb/tools/Dense.h>
#include <openvdb/tools/VolumeToMesh.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <fstream>
#include <mutex>
#include <stdexcept>
#include <unordered_map>

#include "ngpmpc/common/mesh_index.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/server/trainer.h"

namespace ngpmpc::server {
namespace {

using Clock = std::chrono::steady_clock;
double since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

constexpr float kFieldClamp = 8.f;  // |log density ratio| beyond this carries no information

}  // namespace

void writePly(const std::filesystem::path& path, const Mesh& mesh) {
  std::ofstream out(path, std::ios::binary);
  if (!out) throw std::runtime_error(path.string() + ": cannot open for writing");
  out << "ply\nformat binary_little_endian 1.0\ncomment ngpmpc reconstruction, metres, robot base\n"
      << "element vertex " << mesh.vertices.size() << "\nproperty float x\nproperty float y\n"
      << "property float z\nelement face " << mesh.triangles.size()
      << "\nproperty list uchar int vertex_indices\nend_header\n";
  for (const Eigen::Vector3f& v : mesh.vertices)
    out.write(reinterpret_cast<const char*>(v.data()), 3 * sizeof(float));
  for (const Eigen::Vector3i& t : mesh.triangles) {
    const unsigned char three = 3;
    out.write(reinterpret_cast<const char*>(&three), 1);
    out.write(reinterpret_cast<const char*>(t.data()), 3 * sizeof(int));
  }
  if (!out) throw std::runtime_error(path.string() + ": write failed");
}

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

ExtractionResult extractGeometry(const RadianceFieldTrainer& field, const CameraIntrinsics& camera,
                                 const std::vector<Eigen::Isometry3d>& poses,
                                 const GridSpec& esdf_spec, const Eigen::AlignedBox3d& workspace,
                                 const ExtractionOptions& o) {
  ExtractionResult r;
  // Density grid: the workspace and the ESDF grid, with a margin.
  Eigen::AlignedBox3d box = workspace;
  box.extend(esdf_spec.origin_m);
  box.extend(
      esdf_spec.point(esdf_spec.dims.x() - 1, esdf_spec.dims.y() - 1, esdf_spec.dims.z() - 1));
  box.min().array() -= o.margin_m;
  box.max().array() += o.margin_m;
  const GridSpec dspec = GridSpec::covering(box.min(), box.max(), o.mesh_voxel_m);

  auto t0 = Clock::now();
  DenseGrid field_grid = sampleDensity(field, dspec);
  r.density_voxels = dspec.size();
  // Signed field: log(threshold / density), negative where the density is above the threshold.
  // In log space the linear interpolation of marching cubes follows the steep density edge.
  const float log_thr = float(std::log(o.density_threshold));
  for (float& v : field_grid.values())
    v = std::clamp(log_thr - std::log(std::max(v, 1e-12f)), -kFieldClamp, kFieldClamp);
  r.seconds_density = since(t0);

  t0 = Clock::now();
  Mesh first = marchingCubes(field_grid);
  r.seconds_mesh = since(t0);

  // Visibility: a density-free voxel is observed when the segment from some camera to it is
  // inside that camera's image and crosses no surface. Everything else is occupied unless the
  // caller asks otherwise: nobody looked there.
  t0 = Clock::now();
  if (!o.unobserved_free && !first.triangles.empty()) {
    const MeshIndex index(first.vertices, first.triangles);
    const int nx = dspec.dims.x(), ny = dspec.dims.y(), nz = dspec.dims.z();
    std::vector<Eigen::Isometry3f> T_cam_base;
    std::vector<Eigen::Vector3f> centres;
    for (const Eigen::Isometry3d& T : poses) {
      T_cam_base.push_back(T.inverse().cast<float>());
      centres.push_back(T.translation().cast<float>());
    }
    const float fx = float(camera.fx), fy = float(camera.fy), cx = float(camera.cx),
                cy = float(camera.cy);
    const float w = float(camera.width), h = float(camera.height);
    const float skin = float(0.5 * o.mesh_voxel_m);
    std::atomic<int64_t> unobserved{0};
    tbb::enumerable_thread_specific<size_t> last_view(0);
    Progress progress("visibility", nx, "slices");
    std::vector<uint8_t> hidden(size_t(dspec.size()), 0);
    tbb::parallel_for(0, nx, [&](int i) {
      size_t& start = last_view.local();
      int64_t local = 0;
      for (int j = 0; j < ny; ++j)
        for (int k = 0; k < nz; ++k) {
          const int64_t idx = dspec.index(i, j, k);
          if (field_grid.values()[idx] <= 0) continue;  // solid already
          const Eigen::Vector3f p = dspec.point(i, j, k).cast<float>();
          bool seen = false;
          for (size_t n = 0; n < poses.size() && !seen; ++n) {
            const size_t v = (start + n) % poses.size();
            const Eigen::Vector3f q = T_cam_base[v] * p;
            if (q.z() <= 1e-3f) continue;
            // Pinhole projection: a distorted camera sees a slightly different border, which
            // only moves the edge of the seen region by a few pixels.
            const float u = fx * q.x() / q.z() + cx, vv = fy * q.y() / q.z() + cy;
            if (u < 0 || u >= w || vv < 0 || vv >= h) continue;
            const Eigen::Vector3f to_cam = centres[v] - p;
            const float dist = to_cam.norm();
            if (index.intersect(p, to_cam / dist, skin, dist) ==
                std::numeric_limits<float>::infinity()) {
              seen = true;
              start = v;
            }
          }
          if (!seen) {
            hidden[size_t(idx)] = 1;
            ++local;
          }
        }
      unobserved += local;
      progress.advance();
    });
    progress.finish();
    r.unobserved_voxels = unobserved.load();
    for (int64_t i = 0; i < dspec.size(); ++i)
      if (hidden[size_t(i)]) field_grid.values()[size_t(i)] = -kFieldClamp;
  }
  r.seconds_visibility = since(t0);

  t0 = Clock::now();
  r.mesh = r.unobserved_voxels > 0 ? marchingCubes(field_grid) : std::move(first);
  r.seconds_mesh += since(t0);
  r.open_edge_share = openEdgeShare(r.mesh, workspace);

  // ESDF: exact distance to the final mesh, sign from the field.
  t0 = Clock::now();
  r.esdf = DenseGrid(esdf_spec);
  if (r.mesh.triangles.empty()) {
    // No surface anywhere: everything is free (or everything unobserved is solid, which would
    // have made a surface): distances are unbounded.
    std::fill(r.esdf.values().begin(), r.esdf.values().end(), std::numeric_limits<float>::max());
  } else {
    const MeshIndex index(r.mesh.vertices, r.mesh.triangles);
    const int nx = esdf_spec.dims.x(), ny = esdf_spec.dims.y(), nz = esdf_spec.dims.z();
    const double near_surface = 2 * o.mesh_voxel_m;
    Progress progress("esdf", nx, "slices");
    tbb::parallel_for(0, nx, [&](int i) {
      for (int j = 0; j < ny; ++j)
        for (int k = 0; k < nz; ++k) {
          const Eigen::Vector3d p = esdf_spec.point(i, j, k);
          Eigen::Vector3d q;
          int tri = -1;
          const double d = index.closest(p, std::numeric_limits<double>::infinity(), &q, &tri);
          bool inside = field_grid.sample(p) < 0;
          // Within two density voxels of the surface the interpolated field and the mesh can
          // disagree about the side; the side of the closest triangle decides there (OpenVDB's
          // polygons face the positive, free side).
          if (tri >= 0 && d < near_surface && d > 1e-9) inside = (p - q).dot(index.normal(tri)) < 0;
          r.esdf.at(i, j, k) = float(inside ? -d : d);
        }
      progress.advance();
    });
    progress.finish();
  }
  r.seconds_esdf = since(t0);
  r.occupancy = std::move(field_grid);
  return r;
}

}  // namespace ngpmpc::server
