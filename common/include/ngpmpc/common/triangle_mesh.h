#pragma once
// A triangle mesh: float vertices and int index triples, counter-clockwise seen from outside.
// The one mesh type of the project: the simulator's shapes, the reconstruction's marching cubes
// and the spatial index (MeshIndex) all use it.

#include <Eigen/Core>
#include <filesystem>
#include <vector>

namespace ngpmpc {

struct TriangleMesh {
  std::vector<Eigen::Vector3f> vertices;
  std::vector<Eigen::Vector3i> triangles;
  /// Appends `other`, its indices shifted past this mesh's vertices.
  void append(const TriangleMesh& other);
  /// Adds a triangle with three vertices of its own; degenerate ones (two equal corners, or a
  /// cross product negligible against its edges) are skipped.
  void addTriangle(const Eigen::Vector3f& a, const Eigen::Vector3f& b, const Eigen::Vector3f& c);
};

/// Binary little-endian PLY with float vertices and int triangle indices; throws
/// std::runtime_error naming the path when it cannot be written.
void writePly(const std::filesystem::path& path, const TriangleMesh& mesh);

}  // namespace ngpmpc
