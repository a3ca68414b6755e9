// The trainer's settings, independent of the backend that trains: their checks and their
// report.json form.
#include "ngpmpc/recon/trainer.h"

#include <array>

namespace ngpmpc::recon {

namespace {

using T = TrainerConfig;
using H = HashEncodingConfig;

const std::array<Parameter<H>, 5> kHash = {{
    {"levels", "--levels", "", 1, 32, "hash-grid levels (L)", &H::levels},
    {"features_per_level", "--features-per-level", "", 1, 8, "features per hash-grid level (F)",
     &H::features_per_level},
    {"log2_table_size", "--log2-table-size", "", 10, 26, "log2 of the entries per level (T)",
     &H::log2_table_size},
    {"base_resolution", "--base-resolution", "", 2, 1e6,
     "coarsest hash-grid resolution across the encoding cube (N_min)", &H::base_resolution},
    {"finest_resolution", "--finest-resolution", "", 2, 1e6,
     "finest hash-grid resolution across the encoding cube (N_max, at least N_min)",
     &H::finest_resolution},
}};

const std::array<Parameter<T>, 33> kTrainer = {{
    {"density_hidden", "--density-hidden", "", 1, 1024, "density MLP's hidden width",
     &T::density_hidden},
    {"geometry_features", "--geometry-features", "", 1, 256,
     "density MLP's outputs (the first is log-density)", &T::geometry_features},
    {"color_hidden", "--color-hidden", "", 1, 1024, "colour MLP's hidden width", &T::color_hidden},
    {"color_layers", "--color-layers", "", 1, 16, "colour MLP's hidden layers", &T::color_layers},
    {"mlp_bf16", "--mlp-bf16", "", 0, 0,
     "MLP products on bfloat16 operands with float32 sums (weights and gradients stay float32)",
     &T::mlp_bf16},
    {"iterations", "--iterations", "", 1, 1000000, "training steps", &T::iterations},
    {"samples_per_batch", "--samples-per-batch", "", 4096, 1 << 22,
     "samples per training batch (rays per batch adapt to hold about this many)",
     &T::samples_per_batch},
    {"max_samples_per_ray", "--max-samples-per-ray", "", 16, 8192, "most samples one ray may take",
     &T::max_samples_per_ray},
    {"target_samples_per_ray", "--target-samples-per-ray", "", 0, 8192,
     "longer foreground steps on rays that would take more than this (0: off; at most "
     "--max-samples-per-ray)",
     &T::target_samples_per_ray},
    {"learning_rate", "--learning-rate", "", 1e-9, 10, "Adam learning rate", &T::learning_rate},
    {"final_learning_rate_fraction", "--final-learning-rate-fraction", "", 1e-9, 10,
     "the learning rate decays exponentially to this share by the last step",
     &T::final_learning_rate_fraction},
    {"mlp_weight_decay", "--mlp-weight-decay", "", 0, 1, "weight decay of the MLPs' Adam",
     &T::mlp_weight_decay},
    {"coarse_to_fine_start_levels", "--coarse-to-fine-start-levels", "", 1, 32,
     "hash levels trained from the first step (all: off)", &T::coarse_to_fine_start_levels},
    {"coarse_to_fine_fraction", "--coarse-to-fine-fraction", "", 0, 1,
     "share of the steps until every hash level trains", &T::coarse_to_fine_fraction},
    {"distortion_weight", "--distortion-weight", "1/m", 0, 10,
     "weight of Mip-NeRF 360's distortion loss", &T::distortion_weight},
    {"sparsity_weight", "--sparsity-weight", "", 0, 1,
     "weight of the sparsity loss (each ray's optical depth through its kept samples)",
     &T::sparsity_weight},
    {"occupancy_resolution", "--occupancy-resolution", "", 8, 512,
     "occupancy grid cells per side of each cascade", &T::occupancy_resolution},
    {"cascades", "--cascades", "", 1, 8,
     "occupancy cascades (cascade c covers 2^c times the foreground cube)", &T::cascades},
    {"occupancy_interval", "--occupancy-interval", "", 1, 1000000,
     "steps between occupancy updates", &T::occupancy_interval},
    {"occupancy_cells_per_update", "--occupancy-cells-per-update", "", 1, 1 << 24,
     "uniformly drawn cells per occupancy update (plus as many occupied ones)",
     &T::occupancy_cells_per_update},
    {"occupancy_decay", "--occupancy-decay", "", 0, 1,
     "factor on every cell's density at each update", &T::occupancy_decay},
    {"occupancy_warmup_fraction", "--occupancy-warmup-fraction", "", 0, 1,
     "share of the steps before occupancy cells are skipped", &T::occupancy_warmup_fraction},
    {"occupancy_opacity", "--occupancy-opacity", "", 0, 1,
     "a cell is skipped when one step through it is this clear", &T::occupancy_opacity},
    {"near_m", "--near", "m", 0, 100, "nothing closer to the camera is modelled", &T::near_m},
    {"start_at_foreground", "--start-at-foreground", "", 0, 0,
     "rays start where they enter the foreground cube", &T::start_at_foreground},
    {"cone_angle", "--cone-angle", "", 0, 1,
     "step growth with distance outside the foreground cube", &T::cone_angle},
    {"outer_step_cells", "--outer-step-cells", "", 0, 8,
     "smallest step outside the foreground cube, in occupancy cells", &T::outer_step_cells},
    {"transmittance_stop", "--transmittance-stop", "", 0, 1,
     "a ray's samples end where its transmittance falls below this", &T::transmittance_stop},
    {"refine_poses", "--refine-poses", "", 0, 0, "learn a pose correction per frame",
     &T::refine_poses},
    {"pose_learning_rate", "--pose-learning-rate", "", 0, 1, "Adam rate of the pose corrections",
     &T::pose_learning_rate},
    {"pose_start_fraction", "--pose-start-fraction", "", 0, 1,
     "share of the steps before the poses start to move", &T::pose_start_fraction},
    {"learn_exposure", "--learn-exposure", "", 0, 0, "learn a gain per colour channel and frame",
     &T::learn_exposure},
    {"exposure_learning_rate", "--exposure-learning-rate", "", 0, 0.1, "Adam rate of the log gains",
     &T::exposure_learning_rate},
}};

}  // namespace

std::span<const Parameter<HashEncodingConfig>> hashEncodingParameters() { return kHash; }
std::span<const Parameter<TrainerConfig>> trainerParameters() { return kTrainer; }

std::string TrainerConfig::validate() const {
  if (const std::string e = hash.validate(); !e.empty()) return "hash." + e;
  std::string e = validateParameters<TrainerConfig>(kTrainer, *this);
  if (e.empty() && target_samples_per_ray > max_samples_per_ray)
    e = "target_samples_per_ray must be in [0, max_samples_per_ray], got " +
        std::to_string(target_samples_per_ray);
  return e;
}

nlohmann::json TrainerConfig::toJson() const {
  nlohmann::json j = parametersToJson<TrainerConfig>(kTrainer, *this);
  j["hash"] = parametersToJson<HashEncodingConfig>(kHash, hash);
  j["seed"] = seed;
  return j;
}

SceneBox SceneBox::aroundWorkspace(const Eigen::AlignedBox3d& ws, double margin_m) {
  SceneBox b;
  b.side_m = ws.sizes().maxCoeff() + 2 * margin_m;
  b.min_m = ws.center() - Eigen::Vector3d::Constant(0.5 * b.side_m);
  return b;
}

}  // namespace ngpmpc::recon
