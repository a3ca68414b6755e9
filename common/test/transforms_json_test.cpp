#include <gtest/gtest.h>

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
  EXPECT_NE(errorOf(R"({"h": 480, "fl_x": 500, "frames": []})").find("w: missing"),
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
  EXPECT_NE(errorOf(R"({"w": 640, "h": 480, "fl_x": -5, "frames": []})").find("fl_x"),
            std::string::npos);
}

}  // namespace
}  // namespace ngpmpc
