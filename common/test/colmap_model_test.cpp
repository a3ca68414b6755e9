#include <gtest/gtest.h>

#include <fstream>

#include "ngpmpc/common/colmap_model.h"

namespace ngpmpc {
namespace {

const std::filesystem::path kDir = std::filesystem::temp_directory_path() / "ngpmpc_colmap_test";

ColmapModel twoViews() {
  ColmapModel m;
  m.cameras[1] = {1, "OPENCV", 640, 480, {500, 510, 320, 240, -0.1, 0.02, 0.001, -0.002}};
  for (uint32_t id : {1u, 2u}) {
    ColmapImage im;
    im.id = id;
    im.camera_id = 1;
    im.name = id == 1 ? "b.png" : "a.png";
    const Eigen::Isometry3d T_world_cam = lookAt({0.3 * id, 0.1, 0.5}, {0, 0, 0});
    const Eigen::Isometry3d T_cam_world = T_world_cam.inverse();
    im.q_cam_world = Eigen::Quaterniond(T_cam_world.linear());
    im.t_cam_world = T_cam_world.translation();
    m.images.push_back(im);
  }
  for (int i = 0; i < 30; ++i) {
    ColmapPoint p;
    p.xyz = Eigen::Vector3d(0.01 * i, -0.02 * i, 0.005 * i);
    p.rgb = {uint8_t(i), 20, 30};
    p.error = 0.5;
    m.points.push_back(p);
  }
  return m;
}

// COLMAP's binary layout (src/base/reconstruction.cc), written here to read it back.
template <class T>
void put(std::ofstream& out, T v) {
  out.write(reinterpret_cast<const char*>(&v), sizeof v);
}
void writeBinary(const std::filesystem::path& dir, const ColmapModel& m) {
  std::filesystem::create_directories(dir);
  std::ofstream cams(dir / "cameras.bin", std::ios::binary);
  put<uint64_t>(cams, m.cameras.size());
  for (const auto& [id, c] : m.cameras) {
    put<uint32_t>(cams, id);
    put<int32_t>(cams, 4);  // OPENCV
    put<uint64_t>(cams, uint64_t(c.width));
    put<uint64_t>(cams, uint64_t(c.height));
    for (double p : c.params) put<double>(cams, p);
  }
  std::ofstream images(dir / "images.bin", std::ios::binary);
  put<uint64_t>(images, m.images.size());
  for (const ColmapImage& im : m.images) {
    put<uint32_t>(images, im.id);
    for (double q :
         {im.q_cam_world.w(), im.q_cam_world.x(), im.q_cam_world.y(), im.q_cam_world.z()})
      put<double>(images, q);
    for (int a = 0; a < 3; ++a) put<double>(images, im.t_cam_world[a]);
    put<uint32_t>(images, im.camera_id);
    images.write(im.name.c_str(), std::streamsize(im.name.size() + 1));
    put<uint64_t>(images, 1);  // one 2-D point
    put<double>(images, 10.0);
    put<double>(images, 20.0);
    put<int64_t>(images, -1);
  }
  std::ofstream points(dir / "points3D.bin", std::ios::binary);
  put<uint64_t>(points, m.points.size());
  for (size_t n = 0; n < m.points.size(); ++n) {
    const ColmapPoint& p = m.points[n];
    put<uint64_t>(points, n + 1);
    for (int a = 0; a < 3; ++a) put<double>(points, p.xyz[a]);
    for (uint8_t c : p.rgb) put<uint8_t>(points, c);
    put<double>(points, p.error);
    put<uint64_t>(points, 2);
    for (uint32_t v : {1u, 0u, 2u, 0u}) put<uint32_t>(points, v);
  }
}

void expectSameModel(const ColmapModel& a, const ColmapModel& b) {
  ASSERT_EQ(a.cameras.size(), b.cameras.size());
  EXPECT_EQ(a.cameras.at(1).model, b.cameras.at(1).model);
  EXPECT_EQ(a.cameras.at(1).params, b.cameras.at(1).params);
  ASSERT_EQ(a.images.size(), b.images.size());
  for (size_t i = 0; i < a.images.size(); ++i) {
    EXPECT_EQ(a.images[i].name, b.images[i].name);
    EXPECT_TRUE(a.images[i].cameraToWorld().isApprox(b.images[i].cameraToWorld(), 1e-12));
  }
  ASSERT_EQ(a.points.size(), b.points.size());
  EXPECT_TRUE(a.points[7].xyz.isApprox(b.points[7].xyz, 1e-12));
}

TEST(ColmapModel, TextAndBinaryReadTheSameModel) {
  const ColmapModel m = twoViews();
  std::filesystem::remove_all(kDir);
  writeColmapText(kDir / "text", m);
  writeBinary(kDir / "bin", m);
  const ColmapModel text = readColmapModel(kDir / "text"), bin = readColmapModel(kDir / "bin");
  expectSameModel(m, text);
  expectSameModel(m, bin);
  EXPECT_EQ(bin.points[3].track_length, 2);
}

TEST(ColmapModel, DatasetHasCameraToWorldPosesSortedByNameAndTheDistortion) {
  const ColmapModel m = twoViews();
  const ScanDataset d = colmapToDataset(m, "../images");
  ASSERT_EQ(d.frames.size(), 2u);
  EXPECT_EQ(d.frames[0].file_path, "../images/a.png");
  // Camera-to-world: the camera centre is where lookAt put it (-R^T t of COLMAP's pose).
  EXPECT_TRUE(
      d.frames[0].T_base_camera.translation().isApprox(Eigen::Vector3d(0.6, 0.1, 0.5), 1e-12));
  EXPECT_DOUBLE_EQ(d.intrinsics.fy, 510);
  EXPECT_DOUBLE_EQ(d.intrinsics.k1, -0.1);
  EXPECT_DOUBLE_EQ(d.intrinsics.p2, -0.002);
  // Two cameras that differ: refused, with what to do.
  ColmapModel two = m;
  two.cameras[2] = two.cameras[1];
  two.cameras[2].id = 2;
  two.cameras[2].params[0] = 600;
  two.images[1].camera_id = 2;
  try {
    colmapToDataset(two, "");
    FAIL() << "two cameras accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("--ImageReader.single_camera 1"), std::string::npos);
  }
}

TEST(ColmapModel, BadModelsNameTheFileAndTheField) {
  std::filesystem::remove_all(kDir);
  const auto error = [](const std::filesystem::path& dir) {
    try {
      readColmapModel(dir);
    } catch (const std::runtime_error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  std::filesystem::create_directories(kDir / "empty");
  EXPECT_NE(error(kDir / "empty").find("not a COLMAP model"), std::string::npos);
  ColmapModel m = twoViews();
  m.cameras[1].model = "OPENCV_FISHEYE";
  writeColmapText(kDir / "fisheye", m);
  const ColmapModel fisheye = readColmapModel(kDir / "fisheye");
  try {
    colmapIntrinsics(fisheye.cameras.at(1));
    FAIL() << "fisheye accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("OPENCV_FISHEYE): not supported yet"), std::string::npos)
        << e.what();
  }
  m = twoViews();
  m.cameras[1].params.pop_back();
  writeColmapText(kDir / "short", m);
  EXPECT_NE(error(kDir / "short").find("OPENCV has 8 parameters, the file gives 7"),
            std::string::npos);
  writeBinary(kDir / "cut", twoViews());
  std::filesystem::resize_file(kDir / "cut" / "images.bin", 40);
  EXPECT_NE(error(kDir / "cut").find("images.bin: ends early"), std::string::npos)
      << error(kDir / "cut");
}

TEST(ColmapModel, PointsPlyRoundTripAndAsciiPly) {
  std::filesystem::create_directories(kDir);
  const ColmapModel m = twoViews();
  writePointsPly(kDir / "p.ply", m.points);
  const std::vector<Eigen::Vector3d> back = readPointsPly(kDir / "p.ply");
  ASSERT_EQ(back.size(), m.points.size());
  EXPECT_TRUE(back[29].isApprox(m.points[29].xyz, 1e-6));
  std::ofstream(kDir / "a.ply")
      << "ply\nformat ascii 1.0\nelement vertex 2\nproperty double y\n"
         "property double x\nproperty double z\nend_header\n1 2 3\n4 5 6\n";
  const std::vector<Eigen::Vector3d> a = readPointsPly(kDir / "a.ply");
  ASSERT_EQ(a.size(), 2u);
  EXPECT_EQ(a[1], Eigen::Vector3d(5, 4, 6));
}

}  // namespace
}  // namespace ngpmpc
