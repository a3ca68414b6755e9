#pragma once
// A V4L2 capture device (a USB wrist camera, or the kernel's vivid test driver): format
// negotiation (YUYV, MJPEG, RGB24, in the order asked for), memory-mapped streaming with a ring
// of driver buffers, kernel timestamps, exposure control where the device offers it, and clear
// errors for a missing, non-capture or busy device. Frames are converted to RGB with OpenCV
// (YUYV by cvtColor, MJPEG by imdecode).

#include <string>
#include <vector>

#include "ngpmpc/robot/camera/camera_source.h"

namespace ngpmpc::robot {

enum class PixelFormat { kYuyv, kMjpeg, kRgb24 };
const char* toString(PixelFormat f);

struct V4l2Options {
  std::string device = "/dev/video0";
  int width = 640, height = 480;  ///< asked for; the driver may choose the nearest size
  /// Formats to try, in order; the first the device accepts is used.
  std::vector<PixelFormat> formats = {PixelFormat::kYuyv, PixelFormat::kMjpeg};
  int buffers = 4;          ///< driver buffers (2..32)
  int exposure_100us = -1;  ///< manual exposure in 100 us units; -1 leaves the device's auto
  std::string validate() const;
};

class V4l2Camera final : public CameraSource {
 public:
  /// Opens, negotiates and starts streaming. Throws std::runtime_error naming the device and the
  /// reason: missing, not a video capture device, no streaming, busy (another process streams
  /// from it), none of the formats offered.
  explicit V4l2Camera(const V4l2Options& options);
  ~V4l2Camera() override;
  V4l2Camera(const V4l2Camera&) = delete;
  V4l2Camera& operator=(const V4l2Camera&) = delete;

  bool grab(CameraFrame* frame, int timeout_ms) override;
  int width() const override { return width_; }
  int height() const override { return height_; }
  const std::string& name() const override { return name_; }
  PixelFormat format() const { return format_; }
  /// False when the device has no manual exposure control (the request was then ignored).
  bool exposureControlled() const { return exposure_set_; }
  /// The pixel formats the device offers, as V4L2 fourcc strings ("YUYV", "MJPG", ...).
  static std::vector<std::string> offeredFormats(const std::string& device);

 private:
  struct Buffer {
    void* start = nullptr;
    size_t length = 0;
  };
  std::string name_;
  int fd_ = -1;
  int width_ = 0, height_ = 0, bytes_per_line_ = 0;
  PixelFormat format_ = PixelFormat::kYuyv;
  std::vector<Buffer> buffers_;
  bool streaming_ = false, exposure_set_ = false;
  void close();
};

/// YUYV 4:2:2 (`bytes_per_line` per row) to RGB.
cv::Mat yuyvToRgb(const uint8_t* data, int width, int height, int bytes_per_line);
/// A JPEG (MJPEG frame) to RGB; an empty Mat when it does not decode.
cv::Mat mjpegToRgb(const uint8_t* data, size_t size);

}  // namespace ngpmpc::robot
