#pragma once
// The radiance-field trainer behind an interface, and its backend-independent settings: the CPU
// implementation lives in recon/src/cpu/; another backend implements the same interface and is
// checked against the CPU one.

#include <Eigen/Geometry>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/common/transforms_json.h"
#include "ngpmpc/recon/ngp_model.h"

namespace ngpmpc::recon {

struct TrainerConfig {
  HashEncodingConfig hash;
  int density_hidden = 64;
  int geometry_features = 16;  ///< density-MLP outputs; the first is log-density
  int color_hidden = 64;
  int color_layers = 2;
  /// The MLPs' products on bfloat16 operands, summed in float32 (Mlp::setBfloat16).
  bool mlp_bf16 = false;

  int iterations = 3500;            ///< training steps
  int samples_per_batch = 1 << 16;  ///< rays per batch adapt to hold about this many samples
  int max_samples_per_ray = 1024;
  int target_samples_per_ray =
      48;  ///< longer foreground steps on rays that would take more (0: off)
  double learning_rate = 1e-2;
  double final_learning_rate_fraction = 0.1;  ///< exponential decay to this share by the end
  double mlp_weight_decay = 1e-6;
  int coarse_to_fine_start_levels = 4;   ///< hash levels trained from the start (all: off)
  double coarse_to_fine_fraction = 0.5;  ///< share of the iterations until every level is on
  double distortion_weight = 0;          ///< of Mip-NeRF 360's distortion loss (1/m), against haze
  /// Of a sparsity loss: the optical depth of each ray's kept samples, sum sigma_i dt_i, averaged
  /// over the rays. Haze of the table's colour costs nothing photometrically; this makes it cost.
  double sparsity_weight = 2e-5;

  // Occupancy grid: cascades of res^3 cells, cascade c covers 2^c times the foreground cube.
  int occupancy_resolution = 128;
  int cascades = 4;
  int occupancy_interval = 16;               ///< steps between updates
  int occupancy_cells_per_update = 1 << 17;  ///< uniform cells, plus as many occupied ones
  double occupancy_decay = 0.95;
  double occupancy_warmup_fraction = 0.3;  ///< share of the iterations before cells are skipped
  double occupancy_opacity = 0.01;  ///< a cell is skipped when one step through it is this clear

  // Ray marching.
  double near_m = 0.1;              ///< nothing closer to the camera is modelled
  bool start_at_foreground = true;  ///< rays start where they enter the foreground cube
  double cone_angle = 1.0 / 256.0;  ///< step growth with distance, outside the foreground cube
  double outer_step_cells = 4.0;    ///< smallest step outside the foreground cube, in cells
  double transmittance_stop = 1e-4;

  // Per-frame pose refinement (se(3) correction in the camera frame).
  bool refine_poses = true;
  double pose_learning_rate = 5e-5;  ///< Adam rate of the pose corrections
  double pose_start_fraction = 0.2;  ///< share of the iterations before poses start to move

  // Per-frame exposure: a learned gain per colour channel and frame on the rendered colour, so
  // that auto-exposure and white-balance drift between frames are not explained by floaters.
  bool learn_exposure = true;
  double exposure_learning_rate = 1e-3;  ///< Adam rate of the log gains

  uint64_t seed = 1;
  /// Empty when every field is within its range (trainerParameters(), the hash encoding's
  /// table), else the first field that is not, with its range.
  std::string validate() const;
  /// Every parameter by its table name, "hash" (the encoding's table) and "seed".
  nlohmann::json toJson() const;
};

/// The table of TrainerConfig's fields but `hash` (hashEncodingParameters()) and `seed`. The
/// member initialisers above are the defaults.
std::span<const Parameter<TrainerConfig>> trainerParameters();

/// Posed RGB images in memory, checked.
struct TrainingView {
  cv::Mat rgb;  ///< CV_8UC3, RGB order, intrinsics' size
  Eigen::Isometry3d T_base_camera = Eigen::Isometry3d::Identity();  ///< OpenCV camera axes
  std::string name;
};

struct TrainingData {
  /// The fewest views a dataset may be left with after its missing images are skipped.
  static constexpr size_t kMinViews = 2;
  CameraIntrinsics intrinsics;
  std::vector<TrainingView> views;
  std::vector<std::string> skipped_frames;  ///< file_path of each frame without an image
};

/// Reads and checks every image of a dataset (decodes, 8-bit colour, the intrinsics' size);
/// errors name the frame and the field. A frame whose image does not exist is skipped with a
/// warning (frameImagePath; fewer than kMinViews left is an error). With downscale > 1 every image
/// is reduced by that factor as it is read (CameraIntrinsics::downscaled; JPEG is decoded at the
/// reduced size directly), so at most one frame is ever held at full size, and the returned
/// intrinsics are the reduced ones.
TrainingData loadTrainingData(const std::filesystem::path& transforms_json,
                              const ScanDataset& dataset, int downscale = 1);

/// The box the model spends its resolution on: a cube around the workspace with a margin.
struct SceneBox {
  Eigen::Vector3d min_m = Eigen::Vector3d::Zero();
  double side_m = 1.0;
  static SceneBox aroundWorkspace(const Eigen::AlignedBox3d& workspace, double margin_m = 0.05);
};

struct TrainingStats {
  int iteration = 0;
  double loss = 0;                   ///< mean squared error of the last batch (sRGB in [0, 1])
  double loss_ema = 0;               ///< exponential moving average over batches
  double psnr = 0;                   ///< of loss_ema
  int rays = 0;                      ///< in the last batch
  int64_t samples = 0;               ///< marched in the last batch
  int64_t compacted = 0;             ///< of those, before transmittance fell below the stop
  int64_t hash_entries_updated = 0;  ///< hash-table entries sparse Adam updated in the last step
  double occupied_share = 1;         ///< of the cascade-0 occupancy cells
  double samples_per_second = 0;
  double mean_pose_correction_m = 0, mean_pose_correction_deg = 0;
  double mean_abs_log_exposure = 0;  ///< of the per-frame exposure gains
  /// Seconds spent in each phase, summed over all steps so far. seconds_hash_backward is the
  /// hash encoding's backward with its sparse Adam step (one task per level); seconds_adam holds
  /// it too, with the MLPs', background's, exposures' and poses' updates.
  double seconds_occupancy = 0, seconds_march = 0, seconds_encode = 0, seconds_density_mlp = 0,
         seconds_color = 0, seconds_backward = 0, seconds_hash_backward = 0, seconds_adam = 0;
};

class RadianceFieldTrainer {
 public:
  virtual ~RadianceFieldTrainer() = default;
  /// One optimisation step.
  virtual void step() = 0;
  virtual const TrainingStats& stats() const = 0;
  /// Density (1/m) at n world points (xyz interleaved); thread-safe.
  virtual void density(const float* xyz_world, int64_t n, float* sigma) const = 0;
  /// Expected colour (and depth along the ray, +inf where transmittance stays high) of n rays.
  virtual void render(const float* origins, const float* directions, int64_t n, float* rgb,
                      float* depth) const = 0;
  /// Training-view poses after refinement (same order as the training data).
  virtual std::vector<Eigen::Isometry3d> refinedPoses() const = 0;
  virtual const SceneBox& box() const = 0;
  virtual const TrainerConfig& config() const = 0;
};

std::unique_ptr<RadianceFieldTrainer> makeCpuTrainer(const TrainerConfig& config, TrainingData data,
                                                     const SceneBox& box);

}  // namespace ngpmpc::recon
