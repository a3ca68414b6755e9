// The scene reader: every field as the format defines it, and clear errors for bad files.

#include <gtest/gtest.h>

#include <fstream>

#include "ngpmpc/sim/scene.h"
#include "ngpmpc/sim/shapes.h"
#include "test_scenes.h"

namespace ngpmpc::sim {
namespace {

std::string errorOf(const std::string& json, const std::filesystem::path& dir = ".") {
  try {
    parseScene(json, dir, "bad.json");
  } catch (const SceneError& e) {
    return e.what();
  }
  return "no error";
}

TEST(SceneReader, ReadsEveryBundledScene) {
  for (int n = 1; n <= 3; ++n) {
    const Scene s = loadScene(test::bundledScene(n));
    EXPECT_EQ(s.name, "tabletop-" + std::to_string(n));
    EXPECT_EQ(s.objects.size(), 10u);
    EXPECT_TRUE(s.walls);
    for (const SceneObject& o : s.objects) {
      // Every object stands on the table inside the paper's 75 x 60 x 22.5 cm workspace.
      EXPECT_TRUE(o.on_table) << o.name;
      EXPECT_GE(o.bounds_base.min().x(), s.workspace_min.x()) << o.name;
      EXPECT_LE(o.bounds_base.max().x(), s.workspace_max.x()) << o.name;
      EXPECT_GE(o.bounds_base.min().y(), s.workspace_min.y()) << o.name;
      EXPECT_LE(o.bounds_base.max().y(), s.workspace_max.y()) << o.name;
      EXPECT_LE(o.bounds_base.max().z(), s.workspace_max.z()) << o.name;
    }
  }
}

TEST(SceneReader, FieldsAsSpecified) {
  const Scene s = parseScene(R"({"format": "ngpmpc-scene/1", "name": "x",
    "table": {"top_z": 0.1, "center": [0.4, 0.1], "size": [1.0, 0.8], "thickness": 0.05,
              "material": {"texture": "checker", "color": [0.1, 0.2, 0.3], "seed": 3}},
    "workspace": {"min": [0.1, -0.2, 0.1], "max": [0.7, 0.2, 0.3]},
    "objects": [{"name": "c", "shape": {"type": "cylinder", "radius": 0.02, "height": 0.05},
                 "position": [0.5, 0.0, 0.1], "rpy_deg": [0, 0, 90]},
                {"shape": {"type": "box", "size": [0.02, 0.02, 0.02]}, "position": [0.3, 0.0, 0.2],
                 "rpy_deg": [90, 0, 0]}],
    "environment": {"walls": true, "seed": 9}})",
                             ".");
  EXPECT_DOUBLE_EQ(s.table.top_z, 0.1);
  EXPECT_TRUE(s.table.box().min().isApprox(Eigen::Vector3d(-0.1, -0.3, 0.05), 1e-12));
  EXPECT_EQ(s.table.material.texture, TextureKind::kChecker);
  EXPECT_EQ(s.table.material.seed, 3u);
  EXPECT_EQ(s.workspace_max, Eigen::Vector3d(0.7, 0.2, 0.3));
  ASSERT_EQ(s.objects.size(), 2u);
  EXPECT_EQ(s.objects[0].name, "c");
  EXPECT_TRUE(s.objects[0].on_table);
  EXPECT_EQ(s.objects[1].name, "object1");
  EXPECT_FALSE(s.objects[1].on_table);  // floating and rolled
  // Roll about x by 90 degrees maps the object's +z to the base frame's -y.
  EXPECT_TRUE((s.objects[1].T_base_object.linear() * Eigen::Vector3d::UnitZ())
                  .isApprox(-Eigen::Vector3d::UnitY(), 1e-12));
  EXPECT_TRUE(s.walls);
  EXPECT_EQ(s.environment_seed, 9u);
}

TEST(SceneReader, RollPitchYawAreFixedAxesXThenYThenZ) {
  const Eigen::Isometry3d T = poseFromRpyDeg({0, 0, 0}, {90, 90, 0});
  // Rz(0) * Ry(90) * Rx(90) applied to +y: Rx takes y to z, then Ry takes z to x.
  EXPECT_TRUE((T.linear() * Eigen::Vector3d::UnitY()).isApprox(Eigen::Vector3d::UnitX(), 1e-12));
}

struct BadCase {
  const char* name;
  std::string json;
  const char* expected;  // substring of the message: the JSON path and the problem
};

class BadScene : public ::testing::TestWithParam<BadCase> {};

TEST_P(BadScene, FailsNamingThePathAndTheProblem) {
  const std::string msg = errorOf(GetParam().json);
  EXPECT_NE(msg.find(GetParam().expected), std::string::npos) << msg;
  EXPECT_EQ(msg.rfind("bad.json: ", 0), 0u) << msg;
}

INSTANTIATE_TEST_SUITE_P(
    Errors, BadScene,
    ::testing::Values(
        BadCase{"wrong_format", R"({"format": "ngpmpc-scene/2", "table": {}, "workspace": {}})",
                "format: must be \"ngpmpc-scene/1\" (got \"ngpmpc-scene/2\")"},
        BadCase{"no_format", R"({"table": {}})", "format: missing required field"},
        BadCase{"missing_table_field",
                R"({"format": "ngpmpc-scene/1", "table": {"top_z": 0, "center": [0.5, 0],
                    "size": [1, 1]}, "workspace": {"min": [0,0,0], "max": [1,1,1]}})",
                "table.thickness: missing required field"},
        BadCase{"unknown_shape",
                test::sceneJson(R"([{"shape": {"type": "torus"}, "position": [0.5, 0, 0]}])"),
                "objects[0].shape.type: unknown shape \"torus\""},
        BadCase{"negative_radius",
                test::sceneJson(R"([{"shape": {"type": "cylinder", "radius": 0.02, "height": 0.1},
                    "position": [0.5, 0, 0]}, {"shape": {"type": "sphere", "radius": -0.01},
                    "position": [0.5, 0, 0]}])"),
                "objects[1].shape.radius: must be > 0 (got -0.01)"},
        BadCase{"negative_box_size",
                test::sceneJson(R"([{"shape": {"type": "box", "size": [0.1, -0.2, 0.1]},
                    "position": [0.5, 0, 0]}])"),
                "objects[0].shape.size[1]: must be > 0 (got -0.2)"},
        BadCase{"missing_mesh",
                test::sceneJson(R"([{"shape": {"type": "mesh", "path": "nope/missing.obj"},
                    "position": [0.5, 0, 0]}])"),
                "objects[0].shape.path: mesh file not found"},
        BadCase{"missing_position",
                test::sceneJson(R"([{"shape": {"type": "sphere", "radius": 0.01}}])"),
                "objects[0].position: missing required field"},
        BadCase{"short_position",
                test::sceneJson(
                    R"([{"shape": {"type": "sphere", "radius": 0.01}, "position": [1, 2]}])"),
                "objects[0].position: must be an array of 3 numbers"},
        BadCase{"unknown_texture",
                test::sceneJson(
                    R"([{"shape": {"type": "sphere", "radius": 0.01}, "position": [0.5, 0, 0],
                    "material": {"texture": "marble"}}])"),
                "objects[0].material.texture: unknown texture \"marble\""},
        BadCase{"colour_out_of_range",
                test::sceneJson(
                    R"([{"shape": {"type": "sphere", "radius": 0.01}, "position": [0.5, 0, 0],
                    "material": {"color": [0.5, 1.5, 0]}}])"),
                "objects[0].material.color[1]: must be in [0, 1]"},
        BadCase{"specular_out_of_range",
                test::sceneJson(
                    R"([{"shape": {"type": "sphere", "radius": 0.01}, "position": [0.5, 0, 0],
                    "material": {"specular": 1.5}}])"),
                "objects[0].material.specular: must be in [0, 1] (got 1.5)"},
        BadCase{"capsule_too_short",
                test::sceneJson(R"([{"shape": {"type": "capsule", "radius": 0.05, "height": 0.08},
                    "position": [0.5, 0, 0]}])"),
                "objects[0].shape.height: must be >= 2 * radius"},
        BadCase{
            "bottle_z_not_increasing",
            test::sceneJson(
                R"([{"shape": {"type": "bottle", "profile": [[0.02, 0], [0.03, 0.1], [0.02, 0.05]]},
                    "position": [0.5, 0, 0]}])"),
            "objects[0].shape.profile[2][1]: z must increase strictly"},
        BadCase{"mug_wall_too_thick",
                test::sceneJson(
                    R"([{"shape": {"type": "mug", "radius": 0.04, "height": 0.1, "wall": 0.05,
                    "handle": {"radius": 0.03, "thickness": 0.01}}, "position": [0.5, 0, 0]}])"),
                "objects[0].shape.wall: must be < radius"},
        BadCase{"mug_without_handle",
                test::sceneJson(
                    R"([{"shape": {"type": "mug", "radius": 0.04, "height": 0.1, "wall": 0.005},
                    "position": [0.5, 0, 0]}])"),
                "objects[0].shape.handle: missing required field"},
        BadCase{"bowl_too_tall",
                test::sceneJson(
                    R"([{"shape": {"type": "bowl", "radius": 0.05, "height": 0.06, "wall": 0.005},
                    "position": [0.5, 0, 0]}])"),
                "objects[0].shape.height: must be <= radius"},
        BadCase{
            "empty_workspace",
            R"({"format": "ngpmpc-scene/1", "table": {"top_z": 0, "center": [0.5, 0], "size": [1, 1],
                    "thickness": 0.04}, "workspace": {"min": [0, 0, 0], "max": [1, 0, 1]}})",
            "workspace.max[1]: must be > min[1]"},
        BadCase{"not_json", "{\"format\": ", "not valid JSON"},
        BadCase{"string_for_number",
                test::sceneJson(
                    R"([{"shape": {"type": "sphere", "radius": "big"}, "position": [0.5, 0, 0]}])"),
                "objects[0].shape.radius: must be a number"}),
    [](const ::testing::TestParamInfo<BadCase>& info) { return std::string(info.param.name); });

TEST(SceneReader, MissingFileAndUnreadableMesh) {
  EXPECT_THROW(loadScene("/nonexistent/scene.json"), SceneError);
  const auto dir = std::filesystem::temp_directory_path() / "ngpmpc_scene_test";
  std::filesystem::create_directories(dir);
  std::ofstream(dir / "garbage.obj") << "this is not a mesh\n";
  const std::string msg =
      errorOf(test::sceneJson(R"([{"shape": {"type": "mesh", "path": "garbage.obj"},
      "position": [0.5, 0, 0]}])"),
              dir);
  EXPECT_NE(msg.find("objects[0].shape.path: "), std::string::npos) << msg;
  EXPECT_NE(msg.find("garbage.obj"), std::string::npos) << msg;
}

TEST(BundledScenes, ModelThePapersCases) {
  // Scene 2: two bottles 1 to 2 cm apart (closest surfaces, from their widest radii).
  const Scene s2 = loadScene(test::bundledScene(2));
  const SceneObject& a = s2.objects[0];
  const SceneObject& b = s2.objects[1];
  ASSERT_EQ(a.shape->type(), "bottle");
  ASSERT_EQ(b.shape->type(), "bottle");
  const double gap = (a.T_base_object.translation() - b.T_base_object.translation()).norm() -
                     a.shape->bounds().max().x() - b.shape->bounds().max().x();
  EXPECT_GE(gap, 0.01);
  EXPECT_LE(gap, 0.02);
  // Scene 3: a mug and a bowl.
  const Scene s3 = loadScene(test::bundledScene(3));
  int mugs = 0, bowls = 0;
  for (const SceneObject& o : s3.objects) {
    mugs += o.shape->type() == "mug";
    bowls += o.shape->type() == "bowl";
  }
  EXPECT_GE(mugs, 1);
  EXPECT_GE(bowls, 1);
}

}  // namespace
}  // namespace ngpmpc::sim
