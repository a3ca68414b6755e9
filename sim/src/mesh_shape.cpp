#include "ngpmpc/sim/mesh_shape.h"

#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <assimp/Importer.hpp>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "ngpmpc/common/mesh_index.h"

namespace ngpmpc::sim {

using Eigen::Vector3d;

TriangleMesh loadMeshFile(const std::filesystem::path& path, double scale) {
  if (!std::filesystem::is_regular_file(path))
    throw std::runtime_error(path.string() + ": mesh file not found");
  Assimp::Importer importer;
  // No normal fixing or welding heuristics: the geometry must stay what the file says.
  const aiScene* scene =
      importer.ReadFile(path.string(), aiProcess_Triangulate | aiProcess_PreTransformVertices |
                                           aiProcess_JoinIdenticalVertices | aiProcess_SortByPType);
  if (!scene || !scene->mRootNode)
    throw std::runtime_error(path.string() + ": cannot read mesh: " + importer.GetErrorString());
  TriangleMesh mesh;
  for (unsigned m = 0; m < scene->mNumMeshes; ++m) {
    const aiMesh* am = scene->mMeshes[m];
    const int offset = int(mesh.vertices.size());
    for (unsigned v = 0; v < am->mNumVertices; ++v) {
      const aiVector3D& p = am->mVertices[v];
      if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z))
        throw std::runtime_error(path.string() + ": vertex " + std::to_string(v) +
                                 " is not finite");
      mesh.vertices.emplace_back(float(p.x * scale), float(p.y * scale), float(p.z * scale));
    }
    for (unsigned f = 0; f < am->mNumFaces; ++f) {
      const aiFace& face = am->mFaces[f];
      if (face.mNumIndices != 3) continue;  // points and lines carry no surface
      mesh.triangles.emplace_back(offset + int(face.mIndices[0]), offset + int(face.mIndices[1]),
                                  offset + int(face.mIndices[2]));
    }
  }
  if (mesh.triangles.empty()) throw std::runtime_error(path.string() + ": mesh has no triangles");
  return mesh;
}

MeshShape::MeshShape(TriangleMesh mesh, double base_tolerance_m)
    : mesh_(std::move(mesh)), winding_(mesh_), index_(mesh_.vertices, mesh_.triangles) {
  for (const Eigen::Vector3f& v : mesh_.vertices) bounds_.extend(v.cast<double>());
  is_base_.resize(mesh_.triangles.size());
  for (size_t t = 0; t < mesh_.triangles.size(); ++t) {
    const Eigen::Vector3i& tri = mesh_.triangles[t];
    const Vector3d v0 = mesh_.vertices[tri[0]].cast<double>(),
                   v1 = mesh_.vertices[tri[1]].cast<double>(),
                   v2 = mesh_.vertices[tri[2]].cast<double>();
    const Vector3d normal = (v1 - v0).cross(v2 - v0);
    const bool flat = std::abs(v0.z()) <= base_tolerance_m &&
                      std::abs(v1.z()) <= base_tolerance_m && std::abs(v2.z()) <= base_tolerance_m;
    is_base_[t] = flat && normal.z() < -0.9 * normal.norm();
  }
}

double MeshShape::unsignedDistance(const Vector3d& p, bool skip_base, double max_m) const {
  return index_.closest(p, max_m, nullptr, nullptr, skip_base ? is_base_.data() : nullptr);
}

double MeshShape::signedDistance(const Vector3d& p, bool open_base, double bound) const {
  const double to_bounds = bounds_.exteriorDistance(p);
  const bool inside = to_bounds == 0.0 && winding_.inside(p);
  // Every surface point lies in the bounds, so none is farther than this: a finite first
  // radius keeps Embree from visiting the whole mesh before the radius shrinks.
  double radius = to_bounds + bounds_.sizes().norm();
  if (!inside) radius = std::min(radius, bound);
  const double d = unsignedDistance(p, inside && open_base, radius);
  return inside ? -d : d;
}

}  // namespace ngpmpc::sim
