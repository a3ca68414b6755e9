#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "ngpmpc/recon/trainer.h"

namespace ngpmpc::recon {

TrainingData loadTrainingData(const std::filesystem::path& transforms_json,
                              const ScanDataset& dataset) {
  const std::filesystem::path dir = transforms_json.parent_path();
  const CameraIntrinsics& k = dataset.intrinsics;
  if (dataset.frames.empty())
    throw std::runtime_error(transforms_json.string() + ": frames: no frames");
  TrainingData data;
  data.intrinsics = k;
  for (size_t n = 0; n < dataset.frames.size(); ++n) {
    const ScanFrame& f = dataset.frames[n];
    const std::string where = transforms_json.string() + ": frames[" + std::to_string(n) +
                              "].file_path '" + f.file_path + "': ";
    const std::filesystem::path path = dir / f.file_path;
    if (!std::filesystem::is_regular_file(path)) throw std::runtime_error(where + "no such file");
    cv::Mat bgr = cv::imread(path.string(), cv::IMREAD_COLOR);
    if (bgr.empty()) throw std::runtime_error(where + "not a readable image");
    if (bgr.cols != k.width || bgr.rows != k.height)
      throw std::runtime_error(where + "image is " + std::to_string(bgr.cols) + "x" +
                               std::to_string(bgr.rows) + " but the intrinsics (w, h) say " +
                               std::to_string(k.width) + "x" + std::to_string(k.height));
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
