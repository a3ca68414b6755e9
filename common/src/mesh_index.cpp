#include "ngpmpc/common/mesh_index.h"

#include <stdexcept>

#include "ngpmpc/common/embree_device.h"

namespace ngpmpc {

using Eigen::Vector3d;

Vector3d closestPointOnTriangle(const Vector3d& p, const Vector3d& a, const Vector3d& b,
                                const Vector3d& c) {
  const Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return a;
  const Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return b;
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return a + (d1 / (d1 - d3)) * ab;
  const Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return c;
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return a + (d2 / (d2 - d6)) * ac;
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0)
    return b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b);
  const double denom = 1.0 / (va + vb + vc);
  return a + ab * (vb * denom) + ac * (vc * denom);
}

struct MeshIndex::Query {
  const MeshIndex* index;
  Vector3d p;
  double best;
  const char* skip;
  Vector3d point = Vector3d::Zero();
  int triangle = -1;
};

bool MeshIndex::callback(RTCPointQueryFunctionArguments* args) {
  auto* q = static_cast<Query*>(args->userPtr);
  const unsigned t = args->primID;
  const MeshIndex& m = *q->index;
  if (q->skip && q->skip[t]) return false;
  const Vector3d c = closestPointOnTriangle(q->p, m.v0_[t], m.v1_[t], m.v2_[t]);
  const double d = (c - q->p).norm();
  if (d < q->best) {
    q->best = d;
    q->point = c;
    q->triangle = int(t);
    // Embree keeps a float radius; pad it so that float rounding never prunes the answer.
    args->query->radius = float(d * (1 + 1e-6) + 1e-7);
    return true;
  }
  return false;
}

MeshIndex::MeshIndex(const std::vector<Eigen::Vector3f>& vertices,
                     const std::vector<Eigen::Vector3i>& triangles) {
  const size_t n = triangles.size();
  if (n == 0) throw std::invalid_argument("MeshIndex: the mesh has no triangles");
  v0_.resize(n);
  v1_.resize(n);
  v2_.resize(n);
  for (size_t t = 0; t < n; ++t) {
    for (int a = 0; a < 3; ++a)
      if (triangles[t][a] < 0 || size_t(triangles[t][a]) >= vertices.size())
        throw std::invalid_argument("MeshIndex: triangle " + std::to_string(t) +
                                    " refers to a missing vertex");
    v0_[t] = vertices[triangles[t][0]].cast<double>();
    v1_[t] = vertices[triangles[t][1]].cast<double>();
    v2_[t] = vertices[triangles[t][2]].cast<double>();
  }
  scene_ = rtcNewScene(embreeDevice());
  rtcSetSceneFlags(scene_, RTC_SCENE_FLAG_ROBUST);
  rtcSetSceneBuildQuality(scene_, RTC_BUILD_QUALITY_HIGH);
  RTCGeometry geom = rtcNewGeometry(embreeDevice(), RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* vb = static_cast<float*>(rtcSetNewGeometryBuffer(
      geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), vertices.size()));
  auto* ib = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), n));
  for (size_t v = 0; v < vertices.size(); ++v)
    for (int a = 0; a < 3; ++a) vb[3 * v + a] = vertices[v][a];
  for (size_t t = 0; t < n; ++t)
    for (int a = 0; a < 3; ++a) ib[3 * t + a] = unsigned(triangles[t][a]);
  rtcCommitGeometry(geom);
  rtcAttachGeometry(scene_, geom);
  rtcReleaseGeometry(geom);
  rtcCommitScene(scene_);
  checkEmbree("MeshIndex scene build");
}

MeshIndex::~MeshIndex() {
  if (scene_) rtcReleaseScene(scene_);
}

double MeshIndex::distance(const Vector3d& p, double max_m) const {
  return closest(p, max_m, nullptr, nullptr);
}

double MeshIndex::closest(const Vector3d& p, double max_m, Vector3d* point, int* triangle,
                          const char* skip) const {
  Query q{this, p, max_m, skip};
  RTCPointQuery query;
  query.x = float(p.x());
  query.y = float(p.y());
  query.z = float(p.z());
  query.time = 0.f;
  query.radius = float(std::min(max_m, 1e6) * (1 + 1e-6) + 1e-7);
  RTCPointQueryContext context;
  rtcInitPointQueryContext(&context);
  rtcPointQuery(scene_, &query, &context, &MeshIndex::callback, &q);
  if (point) *point = q.point;
  if (triangle) *triangle = q.triangle;
  return q.best;
}

float MeshIndex::intersect(const Eigen::Vector3f& o, const Eigen::Vector3f& d, float t_near,
                           float t_far) const {
  RTCIntersectContext context;
  rtcInitIntersectContext(&context);
  RTCRayHit rh = embreeRay(o, d, t_near, t_far);
  rtcIntersect1(scene_, &context, &rh);
  return rh.hit.geomID == RTC_INVALID_GEOMETRY_ID ? std::numeric_limits<float>::infinity()
                                                  : rh.ray.tfar;
}

}  // namespace ngpmpc
