#include "ngpmpc/common/triangle_mesh.h"

#include <Eigen/Geometry>
#include <fstream>
#include <stdexcept>

namespace ngpmpc {

void TriangleMesh::append(const TriangleMesh& other) {
  const int offset = int(vertices.size());
  vertices.insert(vertices.end(), other.vertices.begin(), other.vertices.end());
  for (const Eigen::Vector3i& t : other.triangles) triangles.push_back(t.array() + offset);
}

void TriangleMesh::addTriangle(const Eigen::Vector3f& a, const Eigen::Vector3f& b,
                               const Eigen::Vector3f& c) {
  // Skip degenerate triangles (two corners on the axis of revolution). The test is relative,
  // since fused multiply-adds leave a tiny non-zero cross product of two equal edges.
  if (a == b || b == c || a == c) return;
  const float ab2 = (b - a).squaredNorm(), ac2 = (c - a).squaredNorm();
  if ((b - a).cross(c - a).squaredNorm() <= 1e-10f * ab2 * ac2) return;
  const int n = int(vertices.size());
  vertices.push_back(a);
  vertices.push_back(b);
  vertices.push_back(c);
  triangles.emplace_back(n, n + 1, n + 2);
}

void writePly(const std::filesystem::path& path, const TriangleMesh& mesh) {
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
  out.close();  // the last buffered bytes: a full disk shows here
  if (!out) throw std::runtime_error(path.string() + ": write failed");
}

}  // namespace ngpmpc
