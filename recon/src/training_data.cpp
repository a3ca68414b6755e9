#include <cstdio>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <stdexcept>

#include "ngpmpc/common/image_header.h"
#include "ngpmpc/recon/trainer.h"

namespace ngpmpc::recon {

namespace {

std::string sizeText(int w, int h) { return std::to_string(w) + "x" + std::to_string(h); }

/// The image at `path` reduced by `factor` to the `reduced` camera's size, in BGR; empty when it
/// does not decode. `error` is set when it decodes to another size than the full camera's.
cv::Mat readReduced(const std::filesystem::path& path, const CameraIntrinsics& full,
                    const CameraIntrinsics& reduced, int factor, std::string& error) {
  const cv::Size want(reduced.width, reduced.height);
  if (factor == 2 || factor == 4 || factor == 8) {
    const std::optional<ImageSize> size = imageFileSize(path);
    if (size && *size == ImageSize{full.width, full.height}) {
      // libjpeg's scaled inverse DCT: the frame never exists at full size. Its output is the
      // ceiling of the full size over the factor; the partial last block is dropped as below.
      const int flag = factor == 2   ? cv::IMREAD_REDUCED_COLOR_2
                       : factor == 4 ? cv::IMREAD_REDUCED_COLOR_4
                                     : cv::IMREAD_REDUCED_COLOR_8;
      cv::Mat small = cv::imread(path.string(), flag);
      if (small.cols == (full.width + factor - 1) / factor &&
          small.rows == (full.height + factor - 1) / factor)
        return small(cv::Rect({0, 0}, want)).clone();
    }
    // Another size in the header, or an EXIF rotation: the full decode names what it is.
  }
  cv::Mat bgr = cv::imread(path.string(), cv::IMREAD_COLOR);
  if (bgr.empty()) return bgr;
  if (bgr.cols != full.width || bgr.rows != full.height) {
    error = "image is " + sizeText(bgr.cols, bgr.rows) + " but the intrinsics (w, h) say " +
            sizeText(full.width, full.height);
    return bgr;
  }
  if (factor == 1) return bgr;
  cv::Mat small;
  cv::resize(bgr(cv::Rect(0, 0, want.width * factor, want.height * factor)), small, want, 0, 0,
             cv::INTER_AREA);
  return small;
}

}  // namespace

TrainingData loadTrainingData(const std::filesystem::path& transforms_json,
                              const ScanDataset& dataset, int downscale) {
  const std::filesystem::path dir = transforms_json.parent_path();
  const CameraIntrinsics& k = dataset.intrinsics;
  if (dataset.frames.empty())
    throw std::runtime_error(transforms_json.string() + ": frames: no frames");
  constexpr int kMin = CameraIntrinsics::kMinSide;
  if (downscale < 1 || k.width / downscale < kMin || k.height / downscale < kMin)
    throw std::runtime_error("downscale: " + std::to_string(downscale) +
                             " must be at least 1 and leave " + std::to_string(kMin) + " x " +
                             std::to_string(kMin) + " pixels of the " +
                             sizeText(k.width, k.height) + " images");
  TrainingData data;
  data.intrinsics = downscale > 1 ? k.downscaled(downscale) : k;
  std::vector<std::string> missing;
  for (size_t n = 0; n < dataset.frames.size(); ++n) {
    const ScanFrame& f = dataset.frames[n];
    const std::string where = transforms_json.string() + ": frames[" + std::to_string(n) +
                              "].file_path '" + f.file_path + "': ";
    // A frame listed without its image is skipped, as instant-ngp's users expect (datasets are
    // often pruned by hand); a run with none left is an error below.
    const std::optional<std::filesystem::path> path = frameImagePath(dir, f.file_path);
    if (!path) {
      missing.push_back(f.file_path);
      continue;
    }
    std::string error;
    cv::Mat bgr = readReduced(*path, k, data.intrinsics, downscale, error);
    if (bgr.empty()) throw std::runtime_error(where + "not a readable image");
    if (!error.empty()) throw std::runtime_error(where + error);
    const Eigen::Matrix4d M = f.T_base_camera.matrix();
    if (!M.allFinite()) throw std::runtime_error(where + "transform_matrix is not finite");
    TrainingView v;
    cv::cvtColor(bgr, v.rgb, cv::COLOR_BGR2RGB);
    v.T_base_camera = f.T_base_camera;
    v.name = f.file_path;
    data.views.push_back(std::move(v));
  }
  if (!missing.empty()) {
    std::fprintf(stderr,
                 "warning: %s: %zu of %zu frames have no image and are skipped (first: %s)\n",
                 transforms_json.string().c_str(), missing.size(), dataset.frames.size(),
                 missing.front().c_str());
    data.skipped_frames = missing;
  }
  if (data.views.size() < TrainingData::kMinViews)
    throw std::runtime_error(
        transforms_json.string() + ": frames: " + std::to_string(data.views.size()) + " of " +
        std::to_string(dataset.frames.size()) + " frames have an image; at least " +
        std::to_string(TrainingData::kMinViews) + " are needed" +
        (missing.empty() ? "" : " (first missing: " + missing.front() + ")"));
  return data;
}

}  // namespace ngpmpc::recon
