#include <gtest/gtest.h>

#include <cmath>
#include <fstream>

#include "ngpmpc/common/transforms_json.h"

namespace ngpmpc {
namespace {

const std::filesystem::path kDir = std::filesystem::temp_directory_path() / "ngpmpc_tj_test";

TEST(TransformsJson, RoundTripInOpenGlAxes) {
  std::filesystem::create_directories(kDir);
  ScanDataset d;
  d.intrinsics = CameraIntrinsics::fromFov(640, 480, 60);
  d.intrinsics.k1 = -0.1;
  ScanFrame f;
  f.file_path = "images/0000.png";
  f.T_base_camera = lookAt({0.2, 0.1, 0.5}, {0.5, 0, 0});
  d.frames.push_back(f);
  writeTransformsJson(kDir / "t.json", d);
  const ScanDataset r = readTransformsJson(kDir / "t.json");
  ASSERT_EQ(r.frames.size(), 1u);
  EXPECT_TRUE(r.frames[0].T_base_camera.isApprox(f.T_base_camera, 1e-12));
  EXPECT_DOUBLE_EQ(r.intrinsics.k1, -0.1);
  // The stored matrix is OpenGL: its third column points away from the view direction.
  std::ifstream in(kDir / "t.json");
  const nlohmann::json j = nlohmann::json::parse(in);
  const Eigen::Vector3d back(j["frames"][0]["transform_matrix"][0][2],
                             j["frames"][0]["transform_matrix"][1][2],
                             j["frames"][0]["transform_matrix"][2][2]);
  EXPECT_TRUE(back.isApprox(-f.T_base_camera.linear().col(2), 1e-12));
}

std::string errorOf(const std::string& text) {
  std::filesystem::create_directories(kDir);
  std::ofstream(kDir / "bad.json") << text;
  try {
    readTransformsJson(kDir / "bad.json");
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "no error";
}

TEST(TransformsJson, BadFilesNameTheField) {
  const std::string head = R"({"w": 640, "h": 480, "fl_x": 500, )";
  EXPECT_NE(errorOf("{").find("not valid JSON"), std::string::npos);
  EXPECT_NE(errorOf(R"({"h": 480, "fl_x": 500, "frames": [{"file_path": "none.png",
      "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]})")
                .find("w, h: missing, and no frame's image exists"),
            std::string::npos);
  EXPECT_NE(errorOf(head + R"("frames": []})").find("frames: must be a non-empty array"),
            std::string::npos);
  EXPECT_NE(
      errorOf(head +
              R"("frames": [{"file_path": "a.png", "transform_matrix": [[1,0,0,0],[0,1,0,0]]}]})")
          .find("frames[0].transform_matrix"),
      std::string::npos);
  EXPECT_NE(errorOf(head + R"("frames": [{"file_path": "a.png", "transform_matrix":
      [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]})")
                .find("not orthonormal"),
            std::string::npos);
  EXPECT_NE(errorOf(head.substr(0, head.find("500")) + R"(-5, "frames": [{"file_path": "a.png",
      "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]})")
                .find("fl_x"),
            std::string::npos);
}

constexpr const char* kIdentity =
    R"("transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]])";

ScanDataset readText(const std::string& text, const std::string& name = "t.json") {
  std::filesystem::create_directories(kDir);
  std::ofstream(kDir / name) << text;
  return readTransformsJson(kDir / name);
}

// The first 24 bytes of a PNG: signature and IHDR with the size, all imageFileSize reads.
void writePngHeader(const std::filesystem::path& path, uint32_t w, uint32_t h) {
  const unsigned char head[24] = {0x89,
                                  'P',
                                  'N',
                                  'G',
                                  '\r',
                                  '\n',
                                  0x1A,
                                  '\n',
                                  0,
                                  0,
                                  0,
                                  13,
                                  'I',
                                  'H',
                                  'D',
                                  'R',
                                  uint8_t(w >> 24),
                                  uint8_t(w >> 16),
                                  uint8_t(w >> 8),
                                  uint8_t(w),
                                  uint8_t(h >> 24),
                                  uint8_t(h >> 16),
                                  uint8_t(h >> 8),
                                  uint8_t(h)};
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(head), 24);
}

TEST(TransformsJson, SyntheticSceneFieldOfViewAndSizeFromTheImage) {
  // instant-ngp's synthetic scenes: camera_angle_x, no w or h, names without extension.
  std::filesystem::create_directories(kDir / "train");
  writePngHeader(kDir / "train" / "r_0.png", 800, 600);
  const ScanDataset d = readText(std::string(R"({"camera_angle_x": 0.6911112070083618,
      "frames": [{"file_path": "./train/r_0", )") +
                                 kIdentity + "}]}");
  EXPECT_EQ(d.intrinsics.width, 800);
  EXPECT_EQ(d.intrinsics.height, 600);
  EXPECT_NEAR(d.intrinsics.fx, 0.5 * 800 / std::tan(0.5 * 0.6911112070083618), 1e-9);
  EXPECT_DOUBLE_EQ(d.intrinsics.fy, d.intrinsics.fx);
  EXPECT_DOUBLE_EQ(d.intrinsics.cx, 400);
  EXPECT_DOUBLE_EQ(d.intrinsics.cy, 300);
  EXPECT_FALSE(d.ngp_box.has_value());
  EXPECT_EQ(frameImagePath(kDir, "./train/r_0"), kDir / "./train/r_0.png");
  EXPECT_FALSE(frameImagePath(kDir, "./train/r_1").has_value());
}

TEST(TransformsJson, PerFrameIntrinsicsMustAgree) {
  const std::string frame = std::string(R"({"file_path": "a.png", "w": 640, "h": 480, "fl_x": 500,
      "fl_y": 510, "cx": 320, "cy": 240, "k1": -0.05, )") +
                            kIdentity + "}";
  const ScanDataset d = readText(R"({"frames": [)" + frame + "," + frame + "]}");
  EXPECT_DOUBLE_EQ(d.intrinsics.fy, 510);
  EXPECT_DOUBLE_EQ(d.intrinsics.k1, -0.05);
  std::string other = frame;
  other.replace(other.find("\"fl_x\": 500"), 11, "\"fl_x\": 501");
  const std::string e = errorOf(R"({"frames": [)" + frame + "," + other + "]}");
  EXPECT_NE(e.find("frames[1].fl_x 501"), std::string::npos) << e;
  EXPECT_NE(e.find("per-frame intrinsics must be the same"), std::string::npos) << e;
}

TEST(TransformsJson, FisheyeIsRefusedByName) {
  const std::string e = errorOf(R"({"camera_model": "OPENCV_FISHEYE", "w": 640, "h": 480,
      "fl_x": 500, "frames": [{"file_path": "a.png", )" +
                                std::string(kIdentity) + "}]}");
  EXPECT_NE(e.find("camera_model: \"OPENCV_FISHEYE\" is not supported yet"), std::string::npos)
      << e;
}

TEST(TransformsJson, InstantNgpBoxAndNerfstudioExtras) {
  // The unit cube holds cycle(p) * scale + offset: p.x = (ngp.z - offset.z) / scale, ...
  const ScanDataset d = readText(R"({"w": 640, "h": 480, "fl_x": 500, "aabb_scale": 2,
      "scale": 0.5, "offset": [0.5, 0.25, 1.0], "ply_file_path": "sparse_pc.ply",
      "applied_transform": [[0,1,0,0],[1,0,0,0],[0,0,-1,0]],
      "frames": [{"file_path": "a.png", )" +
                                 std::string(kIdentity) + "}]}");
  ASSERT_TRUE(d.ngp_box.has_value());
  // ngp in [-0.5, 1.5]: x from ngp.z (offset 1.0), y from ngp.x (0.5), z from ngp.y (0.25).
  EXPECT_TRUE(d.ngp_box->min().isApprox(Eigen::Vector3d(-3.0, -2.0, -1.5), 1e-12))
      << d.ngp_box->min().transpose();
  EXPECT_TRUE(d.ngp_box->max().isApprox(Eigen::Vector3d(1.0, 2.0, 2.5), 1e-12))
      << d.ngp_box->max().transpose();
  EXPECT_EQ(d.ply_file_path, "sparse_pc.ply");
  EXPECT_TRUE(d.has_applied_transform);
  EXPECT_DOUBLE_EQ(d.applied_transform.matrix()(2, 2), -1);
}

}  // namespace
}  // namespace ngpmpc
