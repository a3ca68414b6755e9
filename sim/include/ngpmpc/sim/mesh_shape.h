#pragma once
// A shape given by a triangle mesh file (OBJ, PLY, STL, glTF; read with assimp).
// Distance: Embree closest-point queries; sign: the generalized winding number, so meshes that
// are only nearly watertight (scanned objects) still have a well-defined inside.

#include <filesystem>
#include <memory>

#include "ngpmpc/common/mesh_index.h"
#include "ngpmpc/sim/shape.h"
#include "ngpmpc/sim/winding_number.h"

namespace ngpmpc::sim {

/// Reads every mesh in the file, with node transforms applied, as one triangle soup scaled by
/// `scale`. Throws std::runtime_error naming the file on a missing, unreadable or empty file.
TriangleMesh loadMeshFile(const std::filesystem::path& path, double scale);

class MeshShape final : public Shape {
 public:
  /// Triangles lying on z = 0 (within `base_tolerance_m`) and facing down form the base face.
  explicit MeshShape(TriangleMesh mesh, double base_tolerance_m = 5e-4);
  MeshShape(const MeshShape&) = delete;
  MeshShape& operator=(const MeshShape&) = delete;

  std::string type() const override { return "mesh"; }
  double signedDistance(const Eigen::Vector3d& p, bool open_base,
                        double bound = std::numeric_limits<double>::infinity()) const override;
  Eigen::AlignedBox3d bounds() const override { return bounds_; }
  TriangleMesh tessellate(int) const override { return mesh_; }

  /// Unsigned distance to the surface, no farther than `max_m` (returns max_m if nothing closer).
  double unsignedDistance(const Eigen::Vector3d& p, bool skip_base, double max_m) const;
  double windingNumber(const Eigen::Vector3d& p) const { return winding_(p); }
  const TriangleMesh& mesh() const { return mesh_; }

 private:
  TriangleMesh mesh_;
  std::vector<char> is_base_;
  Eigen::AlignedBox3d bounds_;
  WindingNumber winding_;
  MeshIndex index_;
};

}  // namespace ngpmpc::sim
