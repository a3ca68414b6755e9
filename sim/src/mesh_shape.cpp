#include "ngpmpc/sim/mesh_shape.h"

#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <assimp/Importer.hpp>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "ngpmpc/common/embree_device.h"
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

struct MeshQueryAccess {
  struct Query {
    const MeshShape* shape;
    Vector3d p;
    double best;
    bool skip_base;
  };

  static bool callback(RTCPointQueryFunctionArguments* args) {
    auto* q = static_cast<Query*>(args->userPtr);
    const unsigned t = args->primID;
    const MeshShape& s = *q->shape;
    if (q->skip_base && s.is_base_[t]) return false;
    const double d = (closestPointOnTriangle(q->p, s.v0_[t], s.v1_[t], s.v2_[t]) - q->p).norm();
    if (d < q->best) {
      q->best = d;
      // Embree keeps a float radius; pad it so that float rounding never prunes the answer.
      args->query->radius = float(d * (1 + 1e-6) + 1e-7);
      return true;
    }
    return false;
  }
};

MeshShape::MeshShape(TriangleMesh mesh, double base_tolerance_m)
    : mesh_(std::move(mesh)), winding_(mesh_) {
  for (const Eigen::Vector3f& v : mesh_.vertices) bounds_.extend(v.cast<double>());
  const size_t n = mesh_.triangles.size();
  v0_.resize(n);
  v1_.resize(n);
  v2_.resize(n);
  is_base_.resize(n);
  for (size_t t = 0; t < n; ++t) {
    const Eigen::Vector3i& tri = mesh_.triangles[t];
    v0_[t] = mesh_.vertices[tri[0]].cast<double>();
    v1_[t] = mesh_.vertices[tri[1]].cast<double>();
    v2_[t] = mesh_.vertices[tri[2]].cast<double>();
    const Vector3d normal = (v1_[t] - v0_[t]).cross(v2_[t] - v0_[t]);
    const bool flat = std::abs(v0_[t].z()) <= base_tolerance_m &&
                      std::abs(v1_[t].z()) <= base_tolerance_m &&
                      std::abs(v2_[t].z()) <= base_tolerance_m;
    is_base_[t] = flat && normal.z() < -0.9 * normal.norm();
  }
  scene_ = rtcNewScene(embreeDevice());
  rtcSetSceneBuildQuality(scene_, RTC_BUILD_QUALITY_HIGH);
  RTCGeometry geom = rtcNewGeometry(embreeDevice(), RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* vb = static_cast<float*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0,
                                                         RTC_FORMAT_FLOAT3, 3 * sizeof(float),
                                                         mesh_.vertices.size()));
  auto* ib = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), n));
  for (size_t v = 0; v < mesh_.vertices.size(); ++v)
    for (int a = 0; a < 3; ++a) vb[3 * v + a] = mesh_.vertices[v][a];
  for (size_t t = 0; t < n; ++t)
    for (int a = 0; a < 3; ++a) ib[3 * t + a] = unsigned(mesh_.triangles[t][a]);
  rtcCommitGeometry(geom);
  rtcAttachGeometry(scene_, geom);
  rtcReleaseGeometry(geom);
  rtcCommitScene(scene_);
  checkEmbree("MeshShape scene build");
}

MeshShape::~MeshShape() {
  if (scene_) rtcReleaseScene(scene_);
}

double MeshShape::unsignedDistance(const Vector3d& p, bool skip_base, double max_m) const {
  MeshQueryAccess::Query q{this, p, max_m, skip_base};
  RTCPointQuery query;
  query.x = float(p.x());
  query.y = float(p.y());
  query.z = float(p.z());
  query.time = 0.f;
  query.radius = float(std::min(max_m, 1e6) * (1 + 1e-6) + 1e-7);
  RTCPointQueryContext context;
  rtcInitPointQueryContext(&context);
  rtcPointQuery(scene_, &query, &context, &MeshQueryAccess::callback, &q);
  return q.best;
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
