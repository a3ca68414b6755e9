// Mesh shapes: every file format through assimp, exact distance from Embree against the
// analytic box, and a robust inside test on scanned meshes (YCB, from ../shared/data).

#include <gtest/gtest.h>

#include <fstream>
#include <random>

#include "ngpmpc/sim/mesh_shape.h"
#include "ngpmpc/sim/shapes.h"
#include "ngpmpc/sim/winding_number.h"

namespace ngpmpc::sim {
namespace {

using Eigen::Vector3d;

const std::filesystem::path kDir = std::filesystem::temp_directory_path() / "ngpmpc_mesh_test";

std::string base64(const std::string& bytes) {
  static const char* t = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  size_t i = 0;
  for (; i + 2 < bytes.size(); i += 3) {
    const uint32_t v =
        (uint8_t(bytes[i]) << 16) | (uint8_t(bytes[i + 1]) << 8) | uint8_t(bytes[i + 2]);
    for (int s = 18; s >= 0; s -= 6) out += t[(v >> s) & 63];
  }
  if (i < bytes.size()) {
    uint32_t v = uint8_t(bytes[i]) << 16;
    if (i + 1 < bytes.size()) v |= uint8_t(bytes[i + 1]) << 8;
    out += t[(v >> 18) & 63];
    out += t[(v >> 12) & 63];
    out += i + 1 < bytes.size() ? t[(v >> 6) & 63] : '=';
    out += '=';
  }
  return out;
}

// Writes the box's tessellation in a format; returns the path.
std::filesystem::path writeBox(const TriangleMesh& m, const std::string& ext) {
  std::filesystem::create_directories(kDir);
  const auto path = kDir / ("box." + ext);
  std::ofstream f(path, std::ios::binary);
  if (ext == "obj") {
    for (const auto& v : m.vertices) f << "v " << v.x() << " " << v.y() << " " << v.z() << "\n";
    for (const auto& t : m.triangles)
      f << "f " << t[0] + 1 << " " << t[1] + 1 << " " << t[2] + 1 << "\n";
  } else if (ext == "ply") {
    f << "ply\nformat ascii 1.0\nelement vertex " << m.vertices.size()
      << "\nproperty float x\nproperty float y\nproperty float z\nelement face "
      << m.triangles.size() << "\nproperty list uchar int vertex_indices\nend_header\n";
    for (const auto& v : m.vertices) f << v.x() << " " << v.y() << " " << v.z() << "\n";
    for (const auto& t : m.triangles) f << "3 " << t[0] << " " << t[1] << " " << t[2] << "\n";
  } else if (ext == "stl") {
    f << "solid box\n";
    for (const auto& t : m.triangles) {
      const Eigen::Vector3f n = (m.vertices[t[1]] - m.vertices[t[0]])
                                    .cross(m.vertices[t[2]] - m.vertices[t[0]])
                                    .normalized();
      f << "facet normal " << n.x() << " " << n.y() << " " << n.z() << "\nouter loop\n";
      for (int k = 0; k < 3; ++k)
        f << "vertex " << m.vertices[t[k]].x() << " " << m.vertices[t[k]].y() << " "
          << m.vertices[t[k]].z() << "\n";
      f << "endloop\nendfacet\n";
    }
    f << "endsolid box\n";
  } else if (ext == "gltf") {
    std::string bin;
    Eigen::Vector3f lo = m.vertices[0], hi = m.vertices[0];
    for (const auto& v : m.vertices) {
      bin.append(reinterpret_cast<const char*>(v.data()), 12);
      lo = lo.cwiseMin(v);
      hi = hi.cwiseMax(v);
    }
    const size_t vbytes = bin.size();
    for (const auto& t : m.triangles)
      for (int k = 0; k < 3; ++k) {
        const uint32_t idx = uint32_t(t[k]);
        bin.append(reinterpret_cast<const char*>(&idx), 4);
      }
    f << R"({"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
      "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
      "buffers": [{"byteLength": )"
      << bin.size() << R"(, "uri": "data:application/octet-stream;base64,)" << base64(bin)
      << R"("}],
      "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": )"
      << vbytes << R"(, "target": 34962}, {"buffer": 0, "byteOffset": )" << vbytes
      << R"(, "byteLength": )" << bin.size() - vbytes << R"(, "target": 34963}],
      "accessors": [{"bufferView": 0, "componentType": 5126, "count": )"
      << m.vertices.size() << R"(, "type": "VEC3", "min": [)" << lo.x() << "," << lo.y() << ","
      << lo.z() << "], \"max\": [" << hi.x() << "," << hi.y() << "," << hi.z()
      << R"(]}, {"bufferView": 1, "componentType": 5125, "count": )" << 3 * m.triangles.size()
      << R"(, "type": "SCALAR"}]})";
  }
  return path;
}

class MeshFormat : public ::testing::TestWithParam<std::string> {};

TEST_P(MeshFormat, BoxMeshGivesTheAnalyticBoxDistance) {
  const BoxShape box(Vector3d(0.1, 0.06, 0.08));
  const MeshShape mesh(loadMeshFile(writeBox(box.tessellate(0), GetParam()), 1.0));
  EXPECT_EQ(mesh.mesh().triangles.size(), 12u);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-0.1, 0.1);
  for (int n = 0; n < 20000; ++n) {
    const Vector3d p(u(rng), u(rng), 0.04 + u(rng));
    ASSERT_NEAR(mesh.signedDistance(p, false), box.signedDistance(p, false), 1e-6) << p.transpose();
    ASSERT_NEAR(mesh.signedDistance(p, true), box.signedDistance(p, true), 1e-6) << p.transpose();
  }
}

INSTANTIATE_TEST_SUITE_P(Formats, MeshFormat, ::testing::Values("obj", "ply", "stl", "gltf"));

TEST(MeshFile, ScaleAppliesToCoordinates) {
  const BoxShape box(Vector3d(0.1, 0.06, 0.08));
  const TriangleMesh m = loadMeshFile(writeBox(box.tessellate(0), "obj"), 2.0);
  Eigen::AlignedBox3f b;
  for (const auto& v : m.vertices) b.extend(v);
  EXPECT_NEAR(b.max().z(), 0.16f, 1e-6f);
}

TEST(MeshFile, ErrorsNameTheFile) {
  try {
    loadMeshFile(kDir / "absent.obj", 1.0);
    FAIL() << "no error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("absent.obj: mesh file not found"), std::string::npos);
  }
  std::filesystem::create_directories(kDir);
  std::ofstream(kDir / "empty.obj") << "# nothing\n";
  EXPECT_THROW(loadMeshFile(kDir / "empty.obj", 1.0), std::runtime_error);
}

// Reads shared test data: ../shared/data/ycb (YCB object meshes, CC BY 4.0).
std::filesystem::path ycb(const std::string& name) {
  return std::filesystem::path(NGPMPC_SOURCE_DIR) / ".." / "shared" / "data" / "ycb" / name;
}

TEST(WindingNumber, FastMatchesExactOnAScannedMesh) {
  const auto path = ycb("006_mustard_bottle.obj");
  if (!std::filesystem::exists(path)) GTEST_SKIP() << "shared YCB data not found at " << path;
  const TriangleMesh m = loadMeshFile(path, 1.0);
  const WindingNumber w(m);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-0.12, 0.12);
  for (int n = 0; n < 200; ++n) {
    const Vector3d p(u(rng), u(rng), 0.1 + u(rng));
    const double exact = w.exact(p);
    ASSERT_NEAR(w(p), exact, 0.02) << p.transpose();
    if (std::abs(exact - 0.5) > 0.02) {
      ASSERT_EQ(w.inside(p), exact > 0.5) << p.transpose();
    }
  }
}

TEST(MeshShape, ScannedMeshesHaveAnInsideEvenWithHoles) {
  for (const char* name : {"005_tomato_soup_can.obj", "003_cracker_box.obj"}) {
    const auto path = ycb(name);
    if (!std::filesystem::exists(path)) GTEST_SKIP() << "shared YCB data not found at " << path;
    TriangleMesh m = loadMeshFile(path, 1.0);
    Eigen::AlignedBox3f b;
    for (const auto& v : m.vertices) b.extend(v);
    const Vector3d centre = b.center().cast<double>();
    const MeshShape whole(m);
    const double depth = whole.signedDistance(centre, false);
    EXPECT_LT(depth, -0.02) << name;
    EXPECT_GT(whole.signedDistance(centre + Vector3d(0.3, 0, 0), false), 0.2) << name;
    // Punch holes: drop every 50th triangle (2 % of the surface). Ray parity would now be
    // wrong along many rays; the winding number still says inside, and the distance is that
    // of the remaining surface.
    TriangleMesh holed = m;
    holed.triangles.clear();
    for (size_t t = 0; t < m.triangles.size(); ++t)
      if (t % 50 != 0) holed.triangles.push_back(m.triangles[t]);
    const MeshShape punctured(holed);
    EXPECT_NEAR(punctured.signedDistance(centre, false), depth, 0.002) << name;
    EXPECT_GT(punctured.windingNumber(centre), 0.8) << name;
    EXPECT_LT(std::abs(punctured.windingNumber(centre + Vector3d(0.3, 0, 0))), 0.05) << name;
  }
}

}  // namespace
}  // namespace ngpmpc::sim
