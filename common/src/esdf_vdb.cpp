#include "ngpmpc/common/esdf_vdb.h"

#include <openvdb/openvdb.h>

#include <cmath>
#include <fstream>
#include <mutex>
#include <stdexcept>

namespace ngpmpc {
namespace {

void initOpenVdb() {
  static std::once_flag once;
  std::call_once(once, [] { openvdb::initialize(); });
}

}  // namespace

void writeEsdfVdb(const std::filesystem::path& path, const DenseGrid& grid) {
  initOpenVdb();
  const GridSpec& s = grid.spec();
  float max_value = 0.0f;
  for (float v : grid.values()) max_value = std::max(max_value, v);
  auto vdb = openvdb::FloatGrid::create(max_value);
  vdb->setName("esdf");
  vdb->setGridClass(openvdb::GRID_UNKNOWN);
  vdb->insertMeta("units", openvdb::StringMetadata("metres"));
  vdb->insertMeta("sign", openvdb::StringMetadata("negative inside"));
  openvdb::math::Mat4d m = openvdb::math::Mat4d::identity();
  m.setToScale(openvdb::Vec3d(s.voxel_size_m.x(), s.voxel_size_m.y(), s.voxel_size_m.z()));
  m.setTranslation(openvdb::Vec3d(s.origin_m.x(), s.origin_m.y(), s.origin_m.z()));
  vdb->setTransform(openvdb::math::Transform::createLinearTransform(m));
  auto accessor = vdb->getAccessor();
  for (int i = 0; i < s.dims.x(); ++i)
    for (int j = 0; j < s.dims.y(); ++j)
      for (int k = 0; k < s.dims.z(); ++k)
        accessor.setValueOn(openvdb::Coord(i, j, k), grid.at(i, j, k));
  openvdb::io::File file(path.string());
  openvdb::GridPtrVec grids{vdb};
  try {
    file.write(grids);
    file.close();
  } catch (const openvdb::Exception& e) {
    throw std::runtime_error(path.string() + ": cannot write VDB: " + e.what());
  }
}

DenseGrid readEsdfVdb(const std::filesystem::path& path) {
  initOpenVdb();
  openvdb::FloatGrid::Ptr vdb;
  try {
    openvdb::io::File file(path.string());
    file.open();
    openvdb::GridBase::Ptr base;
    if (file.hasGrid("esdf")) {
      base = file.readGrid("esdf");
    } else {
      for (auto it = file.beginName(); it != file.endName(); ++it) {
        auto candidate = file.readGrid(it.gridName());
        if (candidate->isType<openvdb::FloatGrid>()) {
          base = candidate;
          break;
        }
      }
    }
    file.close();
    if (!base) throw std::runtime_error(path.string() + ": no FloatGrid named \"esdf\" in file");
    vdb = openvdb::gridPtrCast<openvdb::FloatGrid>(base);
    if (!vdb) throw std::runtime_error(path.string() + ": grid \"esdf\" is not a FloatGrid");
  } catch (const openvdb::Exception& e) {
    throw std::runtime_error(path.string() + ": cannot read VDB: " + e.what());
  }
  const openvdb::math::Transform& xf = vdb->transform();
  if (!xf.isLinear())
    throw std::runtime_error(path.string() + ": grid transform must be linear (axis-aligned)");
  const openvdb::Vec3d o = xf.indexToWorld(openvdb::Vec3d(0, 0, 0));
  openvdb::Vec3d axis[3];
  for (int a = 0; a < 3; ++a) {
    openvdb::Vec3d e(0, 0, 0);
    e[a] = 1.0;
    axis[a] = xf.indexToWorld(e) - o;
    for (int b = 0; b < 3; ++b) {
      if (b != a && std::abs(axis[a][b]) > 1e-9 * std::abs(axis[a][a]))
        throw std::runtime_error(path.string() +
                                 ": grid transform is rotated; only axis-aligned "
                                 "voxel transforms are supported");
    }
    if (!(axis[a][a] > 0.0))
      throw std::runtime_error(path.string() + ": voxel size must be positive on every axis");
  }
  const openvdb::CoordBBox bbox = vdb->evalActiveVoxelBoundingBox();
  if (bbox.empty()) throw std::runtime_error(path.string() + ": grid has no active voxels");
  GridSpec spec;
  const openvdb::Coord lo = bbox.min(), dim = bbox.dim();
  spec.dims = Eigen::Vector3i(dim.x(), dim.y(), dim.z());
  const openvdb::Vec3d lo_w = xf.indexToWorld(lo);
  spec.origin_m = Eigen::Vector3d(lo_w.x(), lo_w.y(), lo_w.z());
  spec.voxel_size_m = Eigen::Vector3d(axis[0][0], axis[1][1], axis[2][2]);
  if (const std::string err = spec.validate(); !err.empty())
    throw std::runtime_error(path.string() + ": active bounding box: " + err);
  DenseGrid grid(spec, vdb->background());
  auto accessor = vdb->getConstAccessor();
  for (int i = 0; i < spec.dims.x(); ++i)
    for (int j = 0; j < spec.dims.y(); ++j)
      for (int k = 0; k < spec.dims.z(); ++k) {
        const float v = accessor.getValue(lo.offsetBy(i, j, k));
        if (!std::isfinite(v))
          throw std::runtime_error(path.string() + ": voxel (" + std::to_string(i) + ", " +
                                   std::to_string(j) + ", " + std::to_string(k) +
                                   ") is not finite");
        grid.at(i, j, k) = v;
      }
  return grid;
}

DenseGrid readEsdf(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path.string() + ": cannot open");
  char magic[8] = {};
  in.read(magic, sizeof(magic));
  if (std::string(magic, 8) == "NGPESDF1") return readDenseGrid(path);
  return readEsdfVdb(path);
}

}  // namespace ngpmpc
