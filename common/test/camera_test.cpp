#include <gtest/gtest.h>

#include "ngpmpc/common/camera.h"

namespace ngpmpc {
namespace {

TEST(Camera, ProjectInvertsRayWithDistortion) {
  CameraIntrinsics k = CameraIntrinsics::fromFov(640, 480, 65);
  k.k1 = -0.2;
  k.k2 = 0.05;
  k.p1 = 0.001;
  k.p2 = -0.002;
  k.k3 = 0.01;
  for (double u = 0.5; u < 640; u += 37.3)
    for (double v = 0.5; v < 480; v += 29.1) {
      const Eigen::Vector2d back = k.project(k.ray({u, v}));
      EXPECT_NEAR(back.x(), u, 1e-6);
      EXPECT_NEAR(back.y(), v, 1e-6);
    }
}

TEST(Camera, ValidateNamesTheField) {
  CameraIntrinsics k;
  EXPECT_EQ(k.validate(), "");
  k.fx = 0;
  EXPECT_NE(k.validate().find("fl_x"), std::string::npos);
  k = CameraIntrinsics();
  k.cx = 1000;
  EXPECT_NE(k.validate().find("cx"), std::string::npos);
}

TEST(Camera, LookAtPointsTheOpticalAxisAtTheTarget) {
  const Eigen::Isometry3d T = lookAt({0, 0, 1}, {1, 0, 0});
  const Eigen::Vector3d axis = T.linear().col(2);
  EXPECT_TRUE(axis.isApprox(Eigen::Vector3d(1, 0, -1).normalized(), 1e-12));
  // Image "down" (+y) points downwards in the world.
  EXPECT_LT(T.linear().col(1).z(), 0);
  EXPECT_NEAR(T.linear().determinant(), 1.0, 1e-12);
}

}  // namespace
}  // namespace ngpmpc
