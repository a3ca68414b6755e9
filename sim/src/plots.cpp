#include "ngpmpc/sim/plots.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>
#include <stdexcept>

namespace ngpmpc::sim {
namespace {

const cv::Scalar kBlack(0, 0, 0), kGrey(128, 128, 128), kWhite(255, 255, 255);

void write(const std::filesystem::path& png, const cv::Mat& img) {
  if (!cv::imwrite(png.string(), img))
    throw std::runtime_error(png.string() + ": cannot write PNG");
}

void text(cv::Mat& img, const std::string& s, cv::Point at, double scale = 0.45) {
  cv::putText(img, s, at, cv::FONT_HERSHEY_SIMPLEX, scale, kBlack, 1, cv::LINE_AA);
}

// Colours a field image (metres, NaN = no value) and draws its zero level.
cv::Mat colourField(const cv::Mat& field, double range_m) {
  cv::Mat scaled(field.size(), CV_8U);
  for (int r = 0; r < field.rows; ++r)
    for (int c = 0; c < field.cols; ++c) {
      const float v = field.at<float>(r, c);
      const double t = std::isfinite(v) ? std::clamp((v + range_m) / (2 * range_m), 0.0, 1.0) : 0.0;
      scaled.at<uint8_t>(r, c) = uint8_t(std::lround(255 * t));
    }
  cv::Mat colour;
  cv::applyColorMap(scaled, colour, cv::COLORMAP_TURBO);
  for (int r = 0; r < field.rows; ++r)
    for (int c = 0; c < field.cols; ++c) {
      const float v = field.at<float>(r, c);
      if (!std::isfinite(v)) {
        colour.at<cv::Vec3b>(r, c) = cv::Vec3b(128, 128, 128);
        continue;
      }
      const bool zero_crossing = (c + 1 < field.cols && std::isfinite(field.at<float>(r, c + 1)) &&
                                  (v > 0) != (field.at<float>(r, c + 1) > 0)) ||
                                 (r + 1 < field.rows && std::isfinite(field.at<float>(r + 1, c)) &&
                                  (v > 0) != (field.at<float>(r + 1, c) > 0));
      if (zero_crossing) colour.at<cv::Vec3b>(r, c) = cv::Vec3b(0, 0, 0);
    }
  return colour;
}

}  // namespace

void plotAccuracyCurve(const EsdfMetrics& m, const std::filesystem::path& png) {
  const int W = 640, H = 420, left = 60, right = 20, top = 40, bottom = 50;
  cv::Mat img(H, W, CV_8UC3, kWhite);
  const int pw = W - left - right, ph = H - top - bottom;
  auto px = [&](double threshold_cm, double share) {
    return cv::Point(left + int(std::lround(pw * threshold_cm / 5.0)),
                     top + int(std::lround(ph * (1.0 - share))));
  };
  for (int g = 0; g <= 10; ++g) {
    cv::line(img, px(0.5 * g, 0), px(0.5 * g, 1), cv::Scalar(230, 230, 230));
    cv::line(img, px(0, 0.1 * g), px(5, 0.1 * g), cv::Scalar(230, 230, 230));
    text(img, cv::format("%.1f", 0.5 * g), px(0.5 * g, 0) + cv::Point(-10, 18), 0.4);
    text(img, cv::format("%.1f", 0.1 * g), px(0, 0.1 * g) + cv::Point(-38, 4), 0.4);
  }
  cv::rectangle(img, px(0, 1), px(5, 0), kBlack);
  std::vector<cv::Point> curve{px(0, 0)};
  for (const AccuracyPoint& a : m.accuracy_curve) curve.push_back(px(a.threshold_cm, a.share));
  cv::polylines(img, curve, false, cv::Scalar(200, 80, 20), 2, cv::LINE_AA);
  text(img, "share of points with |g| <= 5 cm below the error threshold", {left, 25}, 0.5);
  text(img, "error threshold (cm)", {W / 2 - 70, H - 12}, 0.5);
  text(img,
       m.accuracy_curve.empty() ? std::string("no points")
                                : cv::format("mean L1 %.2f cm, collision %.2f %%",
                                             m.mean_l1_cm_covered, m.collision_pct),
       {left + 10, top + ph - 12}, 0.45);
  write(png, img);
}

void plotSdfSlice(const GroundTruth& truth, const DenseGrid& prediction,
                  const std::filesystem::path& png, double height, double range_m, double pixel_m) {
  const Scene& s = truth.scene();
  const double z = s.table.top_z + height;
  const int cols =
      std::max(2, int(std::lround((s.workspace_max.y() - s.workspace_min.y()) / pixel_m)));
  const int rows =
      std::max(2, int(std::lround((s.workspace_max.x() - s.workspace_min.x()) / pixel_m)));
  // Image up is +x (away from the robot), image right is -y: the view from above, robot below.
  cv::Mat gt(rows, cols, CV_32F), pred(rows, cols, CV_32F);
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      const Eigen::Vector3d p(s.workspace_max.x() - (r + 0.5) * pixel_m,
                              s.workspace_max.y() - (c + 0.5) * pixel_m, z);
      gt.at<float>(r, c) = float(truth.signedDistance(p));
      const float v = prediction.sample(p);
      pred.at<float>(r, c) = std::isfinite(v) ? v : std::numeric_limits<float>::quiet_NaN();
    }
  const int pad = 30, bar = 24;
  cv::Mat img(rows + 2 * pad + bar + 20, 2 * cols + 3 * pad, CV_8UC3, kWhite);
  colourField(gt, range_m).copyTo(img(cv::Rect(pad, pad, cols, rows)));
  colourField(pred, range_m).copyTo(img(cv::Rect(2 * pad + cols, pad, cols, rows)));
  text(img, "ground truth", {pad, pad - 10});
  text(img, "prediction", {2 * pad + cols, pad - 10});
  text(img, cv::format("z = %.3f m (%.0f cm above the table)", z, 100 * height),
       {pad + cols / 2 + 40, pad - 10});
  // Colour bar.
  cv::Mat ramp(1, 2 * cols + pad, CV_32F);
  for (int c = 0; c < ramp.cols; ++c)
    ramp.at<float>(0, c) = float(-range_m + 2 * range_m * c / (ramp.cols - 1));
  cv::Mat ramp_img;
  cv::resize(colourField(ramp, range_m), ramp_img, cv::Size(ramp.cols, bar), 0, 0,
             cv::INTER_NEAREST);
  ramp_img.copyTo(img(cv::Rect(pad, rows + pad + 12, ramp.cols, bar)));
  const int label_y = rows + pad + 12 + bar + 16;
  text(img, cv::format("%.0f cm", -100 * range_m), {pad, label_y});
  text(img, "0", {pad + ramp.cols / 2 - 4, label_y});
  text(img, cv::format("+%.0f cm", 100 * range_m), {pad + ramp.cols - 45, label_y});
  write(png, img);
}

}  // namespace ngpmpc::sim
