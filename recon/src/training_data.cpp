#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <stdexcept>

#include "ngpmpc/recon/trainer.h"

namespace ngpmpc::recon {

namespace {

/// The size in a JPEG's frame header (SOFn), read without decoding; nullopt when the file is
/// not a JPEG or the header is not found.
std::optional<cv::Size> jpegSize(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  const auto byte = [&in]() -> int {
    const int c = in.get();
    return c == std::char_traits<char>::eof() ? -1 : c;
  };
  if (byte() != 0xFF || byte() != 0xD8) return std::nullopt;
  while (in) {
    int marker = byte();
    if (marker != 0xFF) return std::nullopt;
    while (marker == 0xFF) marker = byte();                                   // fill bytes
    if (marker < 0 || marker == 0xD9 || marker == 0xDA) return std::nullopt;  // EOI, SOS
    if (marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) continue;       // no length
    const int hi = byte(), lo = byte();
    if (hi < 0 || lo < 0) return std::nullopt;
    const int length = (hi << 8) | lo;
    if (length < 2) return std::nullopt;
    const bool sof =
        marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (sof) {
      byte();  // precision
      const int h1 = byte(), h0 = byte(), w1 = byte(), w0 = byte();
      if (w0 < 0) return std::nullopt;
      return cv::Size((w1 << 8) | w0, (h1 << 8) | h0);
    }
    in.seekg(length - 2, std::ios::cur);
  }
  return std::nullopt;
}

std::string sizeText(int w, int h) { return std::to_string(w) + "x" + std::to_string(h); }

/// The image at `path` reduced by `factor` to the `reduced` camera's size, in BGR; empty when it
/// does not decode. `error` is set when it decodes to another size than the full camera's.
cv::Mat readReduced(const std::filesystem::path& path, const CameraIntrinsics& full,
                    const CameraIntrinsics& reduced, int factor, std::string& error) {
  const cv::Size want(reduced.width, reduced.height);
  if (factor == 2 || factor == 4 || factor == 8) {
    const std::optional<cv::Size> size = jpegSize(path);
    if (size && *size == cv::Size(full.width, full.height)) {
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
  for (size_t n = 0; n < dataset.frames.size(); ++n) {
    const ScanFrame& f = dataset.frames[n];
    const std::string where = transforms_json.string() + ": frames[" + std::to_string(n) +
                              "].file_path '" + f.file_path + "': ";
    const std::filesystem::path path = dir / f.file_path;
    if (!std::filesystem::is_regular_file(path)) throw std::runtime_error(where + "no such file");
    std::string error;
    cv::Mat bgr = readReduced(path, k, data.intrinsics, downscale, error);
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
  return data;
}

}  // namespace ngpmpc::recon
