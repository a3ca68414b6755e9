#include "ngpmpc/robot/camera/v4l2_camera.h"

#include <fcntl.h>
#include <linux/videodev2.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "ngpmpc/common/clock.h"

namespace ngpmpc::robot {
namespace {

int xioctl(int fd, unsigned long request, void* arg) {
  int r;
  do r = ::ioctl(fd, request, arg);
  while (r < 0 && errno == EINTR);
  return r;
}

uint32_t fourcc(PixelFormat f) {
  switch (f) {
    case PixelFormat::kYuyv:
      return V4L2_PIX_FMT_YUYV;
    case PixelFormat::kMjpeg:
      return V4L2_PIX_FMT_MJPEG;
    case PixelFormat::kRgb24:
      return V4L2_PIX_FMT_RGB24;
  }
  return 0;
}

std::string fourccString(uint32_t f) {
  return {char(f & 0xFF), char((f >> 8) & 0xFF), char((f >> 16) & 0xFF), char((f >> 24) & 0xFF)};
}

}  // namespace

const char* toString(PixelFormat f) {
  switch (f) {
    case PixelFormat::kYuyv:
      return "YUYV";
    case PixelFormat::kMjpeg:
      return "MJPEG";
    case PixelFormat::kRgb24:
      return "RGB24";
  }
  return "?";
}

std::string V4l2Options::validate() const {
  if (width < 16 || width > 8192 || height < 16 || height > 8192)
    return "width and height must be within [16, 8192] pixels, got " + std::to_string(width) +
           " x " + std::to_string(height);
  if (buffers < 2 || buffers > 32)
    return "buffers must be within [2, 32], got " + std::to_string(buffers);
  if (formats.empty()) return "formats must name at least one pixel format";
  if (exposure_100us < -1 || exposure_100us > 100000)
    return "exposure_100us must be -1 (auto) or within [0, 100000], got " +
           std::to_string(exposure_100us);
  return {};
}

V4l2Camera::V4l2Camera(const V4l2Options& o) : name_("v4l2:" + o.device) {
  if (std::string e = o.validate(); !e.empty()) throw std::invalid_argument(name_ + ": " + e);
  auto fail = [&](const std::string& what) {
    const int e = errno;
    close();
    throw std::runtime_error(name_ + ": " + what + ": " + strerror(e));
  };
  fd_ = ::open(o.device.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
  if (fd_ < 0) {
    const int e = errno;
    throw std::runtime_error(name_ + ": cannot open: " + strerror(e) +
                             (e == ENOENT ? " (no such device; is the camera connected?)" : ""));
  }
  v4l2_capability cap{};
  if (xioctl(fd_, VIDIOC_QUERYCAP, &cap) < 0) fail("not a V4L2 device (VIDIOC_QUERYCAP)");
  const uint32_t caps =
      (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
  if (!(caps & V4L2_CAP_VIDEO_CAPTURE)) {
    close();
    throw std::runtime_error(name_ + ": not a video capture device");
  }
  if (!(caps & V4L2_CAP_STREAMING)) {
    close();
    throw std::runtime_error(name_ + ": the device does not support streaming I/O");
  }
  // Format: the first of the list that the driver takes as it is.
  bool negotiated = false;
  std::string tried;
  for (PixelFormat f : o.formats) {
    v4l2_format fmt{};
    fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    fmt.fmt.pix.width = uint32_t(o.width);
    fmt.fmt.pix.height = uint32_t(o.height);
    fmt.fmt.pix.pixelformat = fourcc(f);
    fmt.fmt.pix.field = V4L2_FIELD_NONE;
    if (xioctl(fd_, VIDIOC_S_FMT, &fmt) < 0) {
      if (errno == EBUSY) fail("busy: another process is streaming from it (VIDIOC_S_FMT)");
      fail("VIDIOC_S_FMT");
    }
    tried += std::string(tried.empty() ? "" : ", ") + toString(f);
    if (fmt.fmt.pix.pixelformat != fourcc(f)) continue;
    format_ = f;
    width_ = int(fmt.fmt.pix.width);
    height_ = int(fmt.fmt.pix.height);
    bytes_per_line_ = int(fmt.fmt.pix.bytesperline);
    negotiated = true;
    break;
  }
  if (!negotiated) {
    std::string offered;
    for (const std::string& s : offeredFormats(o.device)) offered += " " + s;
    close();
    throw std::runtime_error(name_ + ": none of the formats " + tried +
                             " is offered (offered:" + offered + ")");
  }
  // Exposure: manual when asked for and offered.
  if (o.exposure_100us >= 0) {
    v4l2_control mode{V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL};
    v4l2_control value{V4L2_CID_EXPOSURE_ABSOLUTE, o.exposure_100us};
    exposure_set_ =
        xioctl(fd_, VIDIOC_S_CTRL, &mode) == 0 && xioctl(fd_, VIDIOC_S_CTRL, &value) == 0;
  }
  v4l2_requestbuffers req{};
  req.count = uint32_t(o.buffers);
  req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  req.memory = V4L2_MEMORY_MMAP;
  if (xioctl(fd_, VIDIOC_REQBUFS, &req) < 0) {
    if (errno == EBUSY) fail("busy: another process is streaming from it (VIDIOC_REQBUFS)");
    fail("VIDIOC_REQBUFS");
  }
  if (req.count < 2) {
    close();
    throw std::runtime_error(name_ + ": the driver gave " + std::to_string(req.count) +
                             " buffers, at least 2 are needed");
  }
  for (uint32_t i = 0; i < req.count; ++i) {
    v4l2_buffer b{};
    b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    b.memory = V4L2_MEMORY_MMAP;
    b.index = i;
    if (xioctl(fd_, VIDIOC_QUERYBUF, &b) < 0) fail("VIDIOC_QUERYBUF");
    void* p = ::mmap(nullptr, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd_, b.m.offset);
    if (p == MAP_FAILED) fail("mmap of a driver buffer");
    buffers_.push_back({p, b.length});
    if (xioctl(fd_, VIDIOC_QBUF, &b) < 0) fail("VIDIOC_QBUF");
  }
  v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (xioctl(fd_, VIDIOC_STREAMON, &type) < 0) fail("VIDIOC_STREAMON");
  streaming_ = true;
}

V4l2Camera::~V4l2Camera() { close(); }

void V4l2Camera::close() {
  if (fd_ < 0) return;
  if (streaming_) {
    v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    xioctl(fd_, VIDIOC_STREAMOFF, &type);
    streaming_ = false;
  }
  for (const Buffer& b : buffers_) ::munmap(b.start, b.length);
  buffers_.clear();
  ::close(fd_);
  fd_ = -1;
}

bool V4l2Camera::grab(CameraFrame* frame, int timeout_ms) {
  pollfd p{fd_, POLLIN, 0};
  const int r = ::poll(&p, 1, timeout_ms);
  if (r == 0) return false;
  if (r < 0) {
    if (errno == EINTR) return false;
    throw std::runtime_error(name_ + ": poll: " + strerror(errno));
  }
  v4l2_buffer b{};
  b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  b.memory = V4L2_MEMORY_MMAP;
  if (xioctl(fd_, VIDIOC_DQBUF, &b) < 0) {
    if (errno == EAGAIN) return false;
    throw std::runtime_error(name_ + ": VIDIOC_DQBUF: " + strerror(errno));
  }
  const uint8_t* data = static_cast<const uint8_t*>(buffers_[b.index].start);
  switch (format_) {
    case PixelFormat::kYuyv:
      frame->rgb = yuyvToRgb(data, width_, height_, bytes_per_line_);
      break;
    case PixelFormat::kMjpeg:
      frame->rgb = mjpegToRgb(data, b.bytesused);
      break;
    case PixelFormat::kRgb24:
      frame->rgb =
          cv::Mat(height_, width_, CV_8UC3, const_cast<uint8_t*>(data), size_t(bytes_per_line_))
              .clone();
      break;
  }
  int64_t t = int64_t(b.timestamp.tv_sec) * 1'000'000'000 + int64_t(b.timestamp.tv_usec) * 1000;
  if ((b.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) != V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC)
    t = t == 0 ? monotonicNs() : realtimeToMonotonicNs(t);
  frame->timestamp_ns = t;
  frame->sequence = b.sequence;
  if (xioctl(fd_, VIDIOC_QBUF, &b) < 0)
    throw std::runtime_error(name_ + ": VIDIOC_QBUF: " + strerror(errno));
  if (frame->rgb.empty())
    throw std::runtime_error(name_ + ": frame " + std::to_string(b.sequence) + " did not decode (" +
                             toString(format_) + ", " + std::to_string(b.bytesused) + " bytes)");
  return true;
}

std::vector<std::string> V4l2Camera::offeredFormats(const std::string& device) {
  std::vector<std::string> out;
  const int fd = ::open(device.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) return out;
  v4l2_fmtdesc d{};
  d.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  for (d.index = 0; xioctl(fd, VIDIOC_ENUM_FMT, &d) == 0; ++d.index)
    out.push_back(fourccString(d.pixelformat));
  ::close(fd);
  return out;
}

cv::Mat yuyvToRgb(const uint8_t* data, int width, int height, int bytes_per_line) {
  const cv::Mat yuyv(height, width, CV_8UC2, const_cast<uint8_t*>(data), size_t(bytes_per_line));
  cv::Mat rgb;
  cv::cvtColor(yuyv, rgb, cv::COLOR_YUV2RGB_YUYV);
  return rgb;
}

cv::Mat mjpegToRgb(const uint8_t* data, size_t size) {
  if (size == 0) return {};
  const cv::Mat buf(1, int(size), CV_8UC1, const_cast<uint8_t*>(data));
  cv::Mat bgr = cv::imdecode(buf, cv::IMREAD_COLOR);
  if (bgr.empty()) return {};
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  return rgb;
}

}  // namespace ngpmpc::robot
