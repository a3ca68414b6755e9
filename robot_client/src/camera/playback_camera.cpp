#include "ngpmpc/robot/camera/playback_camera.h"

#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "ngpmpc/common/clock.h"

namespace ngpmpc::robot {

PlaybackCamera::PlaybackCamera(const std::filesystem::path& path)
    : transforms_(std::filesystem::is_directory(path) ? path / "transforms.json" : path) {
  dataset_ = readTransformsJson(transforms_);
  name_ = "folder:" + transforms_.parent_path().string();
}

bool PlaybackCamera::grab(CameraFrame* frame, int /*timeout_ms*/) {
  if (next_ >= dataset_.frames.size()) return false;
  const ScanFrame& f = dataset_.frames[next_];
  const std::filesystem::path image = transforms_.parent_path() / f.file_path;
  std::ifstream in(image, std::ios::binary);
  if (!in)
    throw std::runtime_error(name_ + ": frame " + std::to_string(next_) + ": cannot read " +
                             image.string());
  encoded_.assign(std::istreambuf_iterator<char>(in), {});
  const cv::Mat bgr =
      cv::imdecode(cv::Mat(1, int(encoded_.size()), CV_8UC1, encoded_.data()), cv::IMREAD_COLOR);
  if (bgr.empty())
    throw std::runtime_error(name_ + ": frame " + std::to_string(next_) + ": " + image.string() +
                             " does not decode");
  if (bgr.cols != width() || bgr.rows != height())
    throw std::runtime_error(name_ + ": frame " + std::to_string(next_) + " is " +
                             std::to_string(bgr.cols) + " x " + std::to_string(bgr.rows) +
                             ", the intrinsics say " + std::to_string(width()) + " x " +
                             std::to_string(height()));
  cv::cvtColor(bgr, frame->rgb, cv::COLOR_BGR2RGB);
  const std::string ext = image.extension().string();
  jpeg_ = ext == ".jpg" || ext == ".jpeg" || ext == ".JPG" || ext == ".JPEG";
  pose_ = f.T_base_camera;
  frame->timestamp_ns = monotonicNs();
  frame->sequence = next_++;
  return true;
}

}  // namespace ngpmpc::robot
