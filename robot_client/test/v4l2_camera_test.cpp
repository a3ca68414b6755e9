// The V4L2 path without a device: conversions against reference images, and the errors. Capture
// itself runs against the kernel's vivid driver in the kernel-interface tests.

#include "ngpmpc/robot/camera/v4l2_camera.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace ngpmpc::robot {
namespace {

// Eight vertical colour bars (white, yellow, cyan, green, magenta, red, blue, black) in RGB.
cv::Mat colourBars(int width, int height) {
  const cv::Vec3b bars[8] = {{255, 255, 255}, {255, 255, 0}, {0, 255, 255}, {0, 255, 0},
                             {255, 0, 255},   {255, 0, 0},   {0, 0, 255},   {0, 0, 0}};
  cv::Mat img(height, width, CV_8UC3);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) img.at<cv::Vec3b>(y, x) = bars[x * 8 / width];
  return img;
}

// RGB to YUYV with the ITU-R BT.601 limited-range equations (what cameras send), row padding
// included to exercise bytes-per-line.
std::vector<uint8_t> toYuyv(const cv::Mat& rgb, int bytes_per_line) {
  std::vector<uint8_t> out(size_t(bytes_per_line) * rgb.rows, 0);
  auto yuv = [](const cv::Vec3b& p, double* y, double* u, double* v) {
    const double r = p[0], g = p[1], b = p[2];
    *y = 16 + 0.257 * r + 0.504 * g + 0.098 * b;
    *u = 128 - 0.148 * r - 0.291 * g + 0.439 * b;
    *v = 128 + 0.439 * r - 0.368 * g - 0.071 * b;
  };
  auto clip = [](double x) { return uint8_t(std::clamp(std::lround(x), 0l, 255l)); };
  for (int r = 0; r < rgb.rows; ++r)
    for (int c = 0; c + 1 < rgb.cols; c += 2) {
      double y0, u0, v0, y1, u1, v1;
      yuv(rgb.at<cv::Vec3b>(r, c), &y0, &u0, &v0);
      yuv(rgb.at<cv::Vec3b>(r, c + 1), &y1, &u1, &v1);
      uint8_t* p = out.data() + size_t(r) * bytes_per_line + 2 * c;
      p[0] = clip(y0);
      p[1] = clip((u0 + u1) / 2);
      p[2] = clip(y1);
      p[3] = clip((v0 + v1) / 2);
    }
  return out;
}

double meanAbsDifference(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat d;
  cv::absdiff(a, b, d);
  const cv::Scalar m = cv::mean(d);
  return (m[0] + m[1] + m[2]) / 3;
}

TEST(V4l2Conversion, YuyvGivesBackTheReferenceColours) {
  const cv::Mat ref = colourBars(64, 16);
  const int stride = 64 * 2 + 32;  // padded rows
  const std::vector<uint8_t> yuyv = toYuyv(ref, stride);
  const cv::Mat rgb = yuyvToRgb(yuyv.data(), 64, 16, stride);
  ASSERT_EQ(rgb.type(), CV_8UC3);
  ASSERT_EQ(rgb.cols, 64);
  ASSERT_EQ(rgb.rows, 16);
  for (int bar = 0; bar < 8; ++bar) {
    const cv::Vec3b got = rgb.at<cv::Vec3b>(8, bar * 8 + 4),
                    want = ref.at<cv::Vec3b>(8, bar * 8 + 4);
    for (int ch = 0; ch < 3; ++ch)
      EXPECT_NEAR(got[ch], want[ch], 4) << "bar " << bar << " channel " << ch;
  }
}

TEST(V4l2Conversion, MjpegDecodesToTheReferenceAndRejectsGarbage) {
  const cv::Mat ref = colourBars(128, 32);
  cv::Mat bgr;
  cv::cvtColor(ref, bgr, cv::COLOR_RGB2BGR);
  std::vector<uint8_t> jpeg;
  ASSERT_TRUE(cv::imencode(".jpg", bgr, jpeg, {cv::IMWRITE_JPEG_QUALITY, 95}));
  const cv::Mat rgb = mjpegToRgb(jpeg.data(), jpeg.size());
  ASSERT_FALSE(rgb.empty());
  EXPECT_LT(meanAbsDifference(rgb, ref), 4.0);
  EXPECT_TRUE(mjpegToRgb(jpeg.data(), 0).empty());
  const std::vector<uint8_t> garbage(500, 0x5A);
  EXPECT_TRUE(mjpegToRgb(garbage.data(), garbage.size()).empty());
}

TEST(V4l2Camera, MissingDeviceAndNonDeviceGiveClearErrors) {
  V4l2Options o;
  o.device = "/dev/ngpmpc-no-such-video";
  try {
    V4l2Camera cam(o);
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("v4l2:/dev/ngpmpc-no-such-video: cannot open"),
              std::string::npos)
        << e.what();
    EXPECT_NE(std::string(e.what()).find("no such device"), std::string::npos) << e.what();
  }
  o.device = "/dev/null";
  try {
    V4l2Camera cam(o);
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("not a V4L2 device"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(V4l2Camera::offeredFormats("/dev/ngpmpc-no-such-video").empty());
}

TEST(V4l2Camera, InvalidOptionsNameTheField) {
  V4l2Options o;
  o.buffers = 1;
  EXPECT_NE(o.validate().find("buffers must be within [2, 32]"), std::string::npos);
  o = {};
  o.width = 5;
  EXPECT_NE(o.validate().find("width and height must be within"), std::string::npos);
  o = {};
  o.formats.clear();
  EXPECT_THROW(V4l2Camera{o}, std::invalid_argument);
}

}  // namespace
}  // namespace ngpmpc::robot
