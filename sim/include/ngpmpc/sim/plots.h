#pragma once
// Pictures of ESDF accuracy, written as PNG with OpenCV.

#include <filesystem>

#include "ngpmpc/common/dense_grid.h"
#include "ngpmpc/sim/ground_truth.h"
#include "ngpmpc/sim/metrics.h"

namespace ngpmpc::sim {

/// Share of near-surface points below each error threshold, against the threshold in cm.
void plotAccuracyCurve(const EsdfMetrics& metrics, const std::filesystem::path& png);

/// A horizontal slice at `height_above_table_m` over the workspace: ground truth on the left,
/// the prediction on the right, Turbo colour map over +-`range_m`, the zero level in black,
/// and grey where the prediction has no value.
void plotSdfSlice(const GroundTruth& truth, const DenseGrid& prediction,
                  const std::filesystem::path& png, double height_above_table_m = 0.07,
                  double range_m = 0.1, double pixel_m = 0.002);

}  // namespace ngpmpc::sim
