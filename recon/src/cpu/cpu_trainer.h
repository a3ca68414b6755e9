#pragma once
// The CPU implementation of RadianceFieldTrainer (trainer.h): instant-NGP's training loop
// restructured for two to a few dozen cores.
//
// One step: draw rays, march them through the occupancy grid (each chunk of rays into its own
// arena, then copied into the batch up to its samples_per_batch samples), encode every sample
// (level by level, so one level's table stays in cache), run the density MLP on all samples,
// composite densities to find where each ray's transmittance falls below the stop, keep only the
// samples before that
// ("compaction"), run the colour MLP on those, composite, and backpropagate through both MLPs,
// the hash tables (sparse Adam over touched entries), the background and the per-frame
// corrections.
//
// Every buffer is sized when the trainer is built, but for the march arenas, which grow over the
// first steps to the largest chunk seen and then keep their size. Work is split into
// fixed blocks of samples whose partial results are reduced in a fixed order, so the result does
// not depend on the number of threads.
//
// Files: cpu/cpu_trainer.cpp (construction, the step, backward and the updates), cpu/passes.cpp
// (the forward pieces shared by training and rendering), cpu/queries.cpp (density, render).

#include <vector>

#include "cpu/environment_map.h"
#include "cpu/frame_corrections.h"
#include "cpu/kernels.h"
#include "cpu/occupancy_grid.h"
#include "cpu/ray_batch.h"
#include "ngpmpc/recon/trainer.h"

namespace ngpmpc::recon::cpu {

constexpr int64_t kOccupancyLanes = 64;  // independent scratch sets for occupancy updates

class CpuTrainer final : public RadianceFieldTrainer {
 public:
  CpuTrainer(const TrainerConfig& config, TrainingData data, const SceneBox& box);

  void step() override;
  const TrainingStats& stats() const override { return stats_; }
  void density(const float* xyz_world, int64_t n, float* sigma) const override;
  void render(const float* origins, const float* directions, int64_t n, float* rgb,
              float* depth) const override;
  std::vector<Eigen::Isometry3d> refinedPoses() const override;
  const SceneBox& box() const override { return box_; }
  const TrainerConfig& config() const override { return config_; }

 private:
  void updateOccupancy(bool full);

  // Pass pieces shared by training and rendering.
  int64_t marchBatch(RayBatch& b, int64_t rays, int64_t max_per_ray, float dt_min,
                     int64_t target_per_ray = 0) const;
  /// One level of the encoding, zeros for a level not yet switched on.
  void encodeLevel(int level, const float* unit, int64_t n, float* out) const;
  void forwardDensity(RayBatch& b, int64_t samples) const;
  void densityMlp(RayBatch& b, int64_t samples) const;
  /// Keeps each ray's samples up to where its transmittance falls below the stop and gathers
  /// what the colour MLP and backward need into compacted order; with keep_all (rendering)
  /// every sample, and only what the colour MLP needs.
  void compact(RayBatch& b, int64_t rays, bool keep_all = false) const;
  void forwardColor(RayBatch& b, int64_t compacted) const;
  void composite(RayBatch& b, int64_t rays) const;
  void densityBlock(const float* unit, int64_t n, float* sigma, Mlp::Workspace& ws, MatrixXf& enc,
                    MatrixXf& out) const;
  /// The density of n (<= kBlock) points from their encodings (columns of `enc`).
  void densityOfEncoded(const Eigen::Ref<const MatrixXf>& enc, int64_t n, float* sigma,
                        Mlp::Workspace& ws, MatrixXf& out) const;

  void makeRays(int64_t rays);
  double backward(int64_t rays, int64_t compacted);
  void applyUpdates(int64_t rays, int64_t compacted, double lr);

  TrainerConfig config_;
  TrainingData data_;
  SceneBox box_;
  HashEncoding encoding_;
  Mlp density_mlp_, color_mlp_;
  std::vector<Eigen::Vector3f> pixel_dirs_;  // camera-frame unit ray per pixel (undistorted)

  // Optimiser state.
  std::vector<float> hash_grad_;
  std::vector<std::vector<uint64_t>> touched_bits_;  // per level, one bit per entry
  SparseAdam hash_adam_;
  std::vector<DenseAdam> mlp_adam_;  // density layers then colour layers
  std::vector<MatrixXf> mlp_grad_;
  // The weight gradients in ranges of elements, each summed over the blocks by one task.
  struct GradientRange {
    size_t matrix;  // into mlp_grad_
    bool density;   // of the density MLP, else the colour MLP
    int layer;
    int64_t begin, end;  // elements
  };
  std::vector<GradientRange> mlp_grad_ranges_;
  EnvironmentMap background_;
  std::vector<double> ray_pose_grad_;      // 6 per ray
  std::vector<double> ray_exposure_grad_;  // 3 per ray
  FrameCorrections corrections_;

  OccupancyGrid occupancy_;
  // Scratch of the occupancy grid's density evaluations, one set per lane.
  std::vector<Mlp::Workspace> occ_ws_;
  std::vector<MatrixXf> occ_out_;

  // Levels of the hash encoding in use: training starts with the coarse ones and adds the finer
  // ones one by one (coarse to fine), so that the fine levels cannot memorise each view's pixels
  // before the coarse ones have found the geometry that all views agree on.
  int active_levels_ = 0;
  RayBatch batch_;
  int iteration_ = 0;
  int64_t rays_per_batch_ = 1024;
  TrainingStats stats_;
};

}  // namespace ngpmpc::recon::cpu
