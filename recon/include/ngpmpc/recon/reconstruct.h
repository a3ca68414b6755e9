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
  /// Find the workspace from the cameras (findWorkspace) instead of reading it; for data that
  /// declares none (`--workspace auto`).
  bool auto_workspace = false;
  /// Metres per unit of the dataset's positions (`--scale`): applied to the camera positions
  /// before anything else, so that a workspace given by hand is in metres. Data with neither
  /// an ngpmpc block nor a scale given is taken as not metric.
  std::optional<double> scale;
  /// Data that is not metric is scaled so that its workspace's longest side is this: the
  /// longest side of the bundled scenes' workspaces (0.75 m), the size every length and density
  /// default was chosen at.
  static constexpr double kNominalWorkspaceSide_m = 0.75;
  /// The most voxels the density grid (and an --esdf-voxel grid) may have: over it, the voxel
  /// is raised until the grid fits, and stderr and report.json say so. 128 M voxels are about
  /// 1.5 GiB of density grid and work arrays (12 bytes a voxel, estimateMemory); the default
  /// tabletop grid is about 17 M (395 x 320 x 133 at 2 mm with its 2 cm margin).
  uint64_t max_grid_voxels = 128ull << 20;
  double esdf_voxel_m = 0;    ///< 0: the 300 x 250 x 90 metric grid of the workspace itself
  double esdf_padding_m = 0;  ///< with esdf_voxel_m: grid beyond the workspace
  int holdout_every = 20;     ///< every n-th frame is held out for PSNR (0: none)
  /// Images are reduced by this integer factor as they are read (1: full size), at most
  /// kMaxDownscale. 0: the smallest factor whose decoded frames fit frame_memory_bytes
  /// (frameDownscale).
  int downscale = 0;
  static constexpr int kMaxDownscale = 64;
  /// The decoded frames' budget for downscale 0. 1 GiB is 358 M pixels of 8-bit RGB, far more
  /// than the rays a default run samples (3500 steps of 2^16 samples, about 48 a ray: ~5 M
  /// rays; 218 M samples measured on tuning seed 5), so a frame set reduced to this budget still
  /// has a pixel of its own for every sampled ray; 120 VGA views take 0.1 GiB and stay at full
  /// size, a 4K video of 300 frames is read at 1/3.
  uint64_t frame_memory_bytes = 1ull << 30;
  /// When set, the density grid and refined poses are saved here (saved_field.h) before the
  /// extraction, so that extraction variants can be scored later without training again.
  std::filesystem::path save_field_dir;
};

/// The ESDF grid a reconstruction writes: esdf_voxel_m over the workspace (and its padding), or
/// the 300 x 250 x 90 metric grid of the workspace itself.
GridSpec esdfGridSpec(const ReconstructOptions& options, const Eigen::AlignedBox3d& workspace);

/// Raises options.esdf_voxel_m (when set) and options.extraction.mesh_voxel_m until the ESDF
/// and density grids over `workspace` hold at most options.max_grid_voxels voxels each; returns
/// one line per change, saying what the grid would have been and the voxel it now has.
std::vector<std::string> applyGridBudget(ReconstructOptions& options,
                                         const Eigen::AlignedBox3d& workspace);

/// The factor the images of a reconstruction are reduced by: options.downscale when set, else
/// the smallest factor whose `frames` decoded images (8-bit RGB) fit options.frame_memory_bytes,
/// at most the one that leaves CameraIntrinsics::kMinSide pixels on each side.
int frameDownscale(const ReconstructOptions& options, size_t frames, int width, int height);

/// An upper estimate of a reconstruction's peak memory, by part. The per-part factors were
/// measured as peak RSS of `ngpmpc reconstruct` (AMD EPYC, 2 cores, Release; 40 and 120 views,
/// 320 x 240 to 2560 x 1920, mesh voxel 2 and 4 mm, three ESDF grids): 0.1 % low to 11 % high.
/// docs/SERVER.md has the table.
struct MemoryEstimate {
  uint64_t trainer_bytes = 0;  ///< hash tables, their gradients and Adam moments, batch buffers
  uint64_t frames_bytes = 0;   ///< decoded 8-bit RGB training images, after frameDownscale
  uint64_t density_bytes = 0;  ///< the extraction's density grid and its per-voxel work arrays
  uint64_t esdf_bytes = 0;     ///< the ESDF and its distance-transform buffers
  uint64_t density_voxels = 0, esdf_values = 0;
  uint64_t total() const { return trainer_bytes + frames_bytes + density_bytes + esdf_bytes; }
  /// "2.1 GiB (trainer 1.0 GiB, 120 frames 0.1 GiB, density grid 375 x 300 x 113 ...)".
  std::string describe() const;
};
MemoryEstimate estimateMemory(const ReconstructOptions& options,
                              const Eigen::AlignedBox3d& workspace, size_t frames, int width,
                              int height);

/// Called after every training step; returning false stops training early (cancellation).
using StepCallback = std::function<bool(const TrainingStats&)>;
/// Called as each stage after training starts ("held_out_psnr", "density", "extraction",
/// "writing"); it may throw to abandon the reconstruction there (a server's cancel).
using StageCallback = std::function<void(const char* stage)>;

/// The extraction's stages as report.json's `extraction_stages` (name, seconds, voxels_freed,
/// voxels_made_solid, in the order they ran), and the one-line summary of them for a log.
nlohmann::json stagesToJson(const std::vector<StageReport>& stages);
std::string stagesLine(const std::vector<StageReport>& stages);

/// Runs the whole chain and writes the outputs into out_dir; returns the report.
nlohmann::json reconstruct(const std::filesystem::path& transforms_json,
                           const ReconstructOptions& options, const std::filesystem::path& out_dir,
                           const StepCallback& on_step = nullptr,
                           const StageCallback& on_stage = nullptr);

/// A workspace for data that declares none: the region the cameras look at in common. Its
/// centre is the point nearest every camera's optical axis (least squares; for axes nearly
/// parallel, a forward-facing capture, the cameras' centroid moved along their mean direction
/// by their median spread); its half side is the median camera distance to that centre times
/// the tangent of half the narrower field of view (what fills a typical frame). Clipped to
/// instant-ngp's box (ScanDataset::ngp_box) when the file has one. With 20 or more sparse
/// `points` (COLMAP's, nerfstudio's ply_file_path) within twice that half side of the centre,
/// the box is instead their 2nd to 98th percentile on each axis, grown by a tenth. `how` says
/// which.
struct FoundWorkspace {
  Eigen::AlignedBox3d box;
  std::string how;
};
FoundWorkspace findWorkspace(const ScanDataset& dataset,
                             const std::vector<Eigen::Vector3d>& points = {});

/// The workspace of a dataset (its ngpmpc.workspace block), or nullopt.
std::optional<Eigen::AlignedBox3d> datasetWorkspace(const ScanDataset& dataset);

/// The field rendered from a camera pose at every stride-th pixel in each direction (from pixel
/// stride / 2 on): CV_32FC3, RGB in [0, 1] (unclamped).
cv::Mat renderView(const RadianceFieldTrainer& field, const CameraIntrinsics& camera,
                   const Eigen::Isometry3d& T_base_camera, int stride);

/// Peak signal-to-noise ratio (dB, 8-bit sRGB) of the field against views at every stride-th
/// pixel in each direction. `reconstruct` also writes the first held-out view beside its render
/// as OUT/held_out.png.
double heldOutPsnr(const RadianceFieldTrainer& field, const CameraIntrinsics& camera,
                   const std::vector<TrainingView>& views, int stride);

}  // namespace ngpmpc::recon
