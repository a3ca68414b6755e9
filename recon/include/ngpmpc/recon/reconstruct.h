#pragma once
// Offline reconstruction, the work behind `ngpmpc reconstruct` and a server job: posed images
// to a trained field, then mesh.ply, esdf.vdb (+ esdf.esdf, dense) and report.json.

#include <Eigen/Geometry>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>

#include "ngpmpc/recon/extraction.h"
#include "ngpmpc/recon/trainer.h"

namespace ngpmpc::recon {

struct ReconstructOptions {
  TrainerConfig trainer;
  ExtractionOptions extraction;
  std::optional<Eigen::AlignedBox3d> workspace;  ///< default: the dataset's ngpmpc.workspace
  double esdf_voxel_m = 0;    ///< 0: the 300 x 250 x 90 metric grid of the workspace itself
  double esdf_padding_m = 0;  ///< with esdf_voxel_m: grid beyond the workspace
  int holdout_every = 20;     ///< every n-th frame is held out for PSNR (0: none)
  /// When set, the density grid and refined poses are saved here (saved_field.h) before the
  /// extraction, so that extraction variants can be scored later without training again.
  std::filesystem::path save_field_dir;
};

/// Called after every training step; returning false stops training early (cancellation).
using StepCallback = std::function<bool(const TrainingStats&)>;

/// Runs the whole chain and writes the outputs into out_dir; returns the report.
nlohmann::json reconstruct(const std::filesystem::path& transforms_json,
                           const ReconstructOptions& options, const std::filesystem::path& out_dir,
                           const StepCallback& on_step = nullptr);

/// The workspace of a dataset (its ngpmpc.workspace block), or nullopt.
std::optional<Eigen::AlignedBox3d> datasetWorkspace(const ScanDataset& dataset);

/// Peak signal-to-noise ratio (dB, 8-bit sRGB) of the field against views at every stride-th
/// pixel in each direction.
double heldOutPsnr(const RadianceFieldTrainer& field, const CameraIntrinsics& camera,
                   const std::vector<TrainingView>& views, int stride);

}  // namespace ngpmpc::recon
