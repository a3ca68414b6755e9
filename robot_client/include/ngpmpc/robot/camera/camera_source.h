#pragma once
// One interface for every camera of the robot: V4L2 devices now; the simulated wrist camera and
// playback come with the scanning work.

#include <opencv2/core.hpp>

#include <cstdint>
#include <string>

namespace ngpmpc::robot {

struct CameraFrame {
  cv::Mat rgb;               ///< 8-bit, 3 channels, RGB order
  int64_t timestamp_ns = 0;  ///< CLOCK_MONOTONIC at capture (the driver's when it gives one)
  uint64_t sequence = 0;     ///< the source's frame counter
};

class CameraSource {
 public:
  virtual ~CameraSource() = default;
  /// Waits up to `timeout_ms` for the next frame. False on timeout; throws std::runtime_error
  /// naming the source when the device fails.
  virtual bool grab(CameraFrame* frame, int timeout_ms) = 0;
  virtual int width() const = 0;
  virtual int height() const = 0;
  virtual const std::string& name() const = 0;
};

}  // namespace ngpmpc::robot
