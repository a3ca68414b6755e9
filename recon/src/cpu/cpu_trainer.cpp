// The CPU trainer: construction, one training step, backward and the parameter updates
// (cpu/cpu_trainer.h describes the step).

#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>
#include <stdexcept>

#include "cpu/cpu_trainer.h"

namespace ngpmpc::recon {
namespace cpu {
namespace {

// The config, or std::invalid_argument naming what is wrong with it (before any member is sized
// from it).
const TrainerConfig& validated(const TrainerConfig& config) {
  if (const std::string e = config.validate(); !e.empty())
    throw std::invalid_argument("trainer config: " + e);
  return config;
}

std::vector<Eigen::Isometry3d> givenPoses(const TrainingData& data) {
  std::vector<Eigen::Isometry3d> poses;
  for (const TrainingView& v : data.views) poses.push_back(v.T_base_camera);
  return poses;
}

}  // namespace

CpuTrainer::CpuTrainer(const TrainerConfig& config, TrainingData data, const SceneBox& box)
    : config_(validated(config)),
      data_(std::move(data)),
      box_(box),
      encoding_(config.hash, config.seed * 31 + 1),
      density_mlp_(encoding_.outputDims(), config.density_hidden, 1, config.geometry_features,
                   config.seed * 31 + 2),
      color_mlp_(config.geometry_features + 16, config.color_hidden, config.color_layers, 3,
                 config.seed * 31 + 3),
      hash_grad_(encoding_.parameters().size(), 0.f),
      hash_adam_(int64_t(encoding_.parameters().size()) / encoding_.features(),
                 encoding_.features()),
      corrections_(givenPoses(data_)),
      occupancy_(config, box) {
  if (data_.views.empty()) throw std::invalid_argument("trainer: no training views");
  density_mlp_.setBfloat16(config_.mlp_bf16);
  color_mlp_.setBfloat16(config_.mlp_bf16);
  const CameraIntrinsics& k = data_.intrinsics;
  pixel_dirs_.resize(size_t(k.width) * k.height);
  for (int v = 0; v < k.height; ++v)
    for (int u = 0; u < k.width; ++u)
      pixel_dirs_[size_t(v) * k.width + u] =
          k.ray(Eigen::Vector2d(u + 0.5, v + 0.5)).normalized().cast<float>();

  touched_bits_.resize(encoding_.levels());
  for (int l = 0; l < encoding_.levels(); ++l)
    touched_bits_[l].assign((encoding_.levelSize(l) + 63) / 64, 0);
  for (const Mlp* m : {&density_mlp_, &color_mlp_})
    for (int l = 0; l <= m->hiddenLayers(); ++l) {
      const MatrixXf& w = m->weights()[size_t(l)];
      for (int64_t e = 0; e < w.size(); e += 1024)
        mlp_grad_ranges_.push_back(
            {mlp_grad_.size(), m == &density_mlp_, l, e, std::min<int64_t>(w.size(), e + 1024)});
      mlp_adam_.emplace_back(w.size());
      mlp_grad_.emplace_back(MatrixXf::Zero(w.rows(), w.cols()));
    }
  active_levels_ = encoding_.levels();
  for (int64_t b = 0; b < kOccupancyLanes; ++b)
    occ_ws_.push_back(density_mlp_.makeWorkspace(kBlock, /*for_backward=*/false));
  occ_out_.assign(kOccupancyLanes, MatrixXf::Zero(density_mlp_.outputs(), kBlock));

  const int64_t samples = config.samples_per_batch;
  batch_.allocate(samples, samples, density_mlp_, color_mlp_, encoding_.outputDims(),
                  encoding_.levels(), config.refine_poses);
  ray_pose_grad_.assign(6 * samples, 0.0);
  ray_exposure_grad_.assign(3 * size_t(batch_.ray_capacity), 0.0);
  rays_per_batch_ = std::max<int64_t>(256, samples / 256);
}

// --- occupancy grid --------------------------------------------------------------------------

void CpuTrainer::updateOccupancy(bool full) {
  // In chunks of the batch's size, each encoded level by level over the cores into the batch's
  // (not yet used) encoding buffer, so that one level's table stays in cache, then the density
  // MLP block by block (lane k takes blocks k, k + lanes, ... with its own scratch): the same
  // values as densityBlock() on each block.
  occupancy_.update(full, iteration_, [&](const float* unit, int64_t m, float* sigma) {
    MatrixXf& enc = batch_.enc;
    const int64_t chunk = enc.cols() / kBlock * kBlock;
    for (int64_t c0 = 0; c0 < m; c0 += chunk) {
      const int64_t cm = std::min(chunk, m - c0);
      parallelFor(encoding_.levels(),
                  [&](int64_t l) { encodeLevel(int(l), &unit[3 * c0], cm, enc.data()); });
      const int64_t blocks = (cm + kBlock - 1) / kBlock;
      parallelFor(kOccupancyLanes, [&](int64_t lane) {
        for (int64_t b = lane; b < blocks; b += kOccupancyLanes) {
          const int64_t s0 = b * kBlock, n = std::min<int64_t>(kBlock, cm - s0);
          densityOfEncoded(enc.middleCols(s0, n), n, &sigma[c0 + s0], occ_ws_[lane],
                           occ_out_[lane]);
        }
      });
    }
  });
  stats_.occupied_share = occupancy_.occupiedShare();
}

// --- training --------------------------------------------------------------------------------

void CpuTrainer::makeRays(int64_t rays) {
  const CameraIntrinsics& k = data_.intrinsics;
  const int frames = int(data_.views.size());
  parallelFor(
      rays,
      [&](int64_t r) {
        Rng rng(config_.seed ^ (uint64_t(iteration_) << 32) ^ uint64_t(r) * 0x2545F4914F6CDD1Dull);
        const int f = int(rng.next() % uint64_t(frames));
        const int u = int(rng.next() % uint64_t(k.width)), v = int(rng.next() % uint64_t(k.height));
        const cv::Vec3b px = data_.views[f].rgb.at<cv::Vec3b>(v, u);
        for (int a = 0; a < 3; ++a) batch_.target[3 * r + a] = float(px[a]) * (1.f / 255.f);
        const Eigen::Vector3f d =
            corrections_.pose(f).linear() * pixel_dirs_[size_t(v) * k.width + u];
        const Eigen::Vector3f o = corrections_.pose(f).translation();
        for (int a = 0; a < 3; ++a) {
          batch_.origin[3 * r + a] = o[a];
          batch_.dir[3 * r + a] = d[a];
        }
        sphericalHarmonics16(d.x(), d.y(), d.z(), &batch_.sh[16 * r]);
        batch_.frame[r] = f;
        batch_.t_start[r] =
            occupancy_.rayStart(o.data(), d.data()) + rng.uniform() * occupancy_.minStep();
      },
      64);
}

double CpuTrainer::backward(int64_t rays, int64_t compacted) {
  RayBatch& b = batch_;
  const float scale = 2.f / (3.f * float(rays));
  const float distortion_scale = float(config_.distortion_weight) / float(rays);
  const float sparsity_scale = float(config_.sparsity_weight) / float(rays);
  const bool learn_exposure = config_.learn_exposure;
  // Compositing: C = sum_i T_i alpha_i c_i + T_end bg with alpha_i = 1 - exp(-sigma_i dt_i).
  // dC/dc_i = w_i; dC/dsigma_i = dt_i (T_{i+1} c_i - S_i), S_i the colour composited behind i.
  parallelFor(
      rays,
      [&](int64_t r) {
        float g[3];
        const float* C = &b.color[3 * r];
        const float* exposure = corrections_.logGains(size_t(b.frame[r]));
        float se = 0;
        for (int a = 0; a < 3; ++a) {
          // The frame's gain on the composited colour; dL/dC and dL/d(log gain).
          const float gain = learn_exposure ? std::exp(exposure[a]) : 1.f;
          const float e = gain * C[a] - b.target[3 * r + a];
          se += e * e;
          g[a] = scale * e * gain;
          ray_exposure_grad_[3 * size_t(r) + a] = double(scale * e * gain * C[a]);
        }
        b.ray_loss[r] = se;
        // The kept samples of a ray are the first kept[r] of its marched ones.
        const int64_t s0 = b.offset[r], j0 = b.kept_offset[r], n = b.kept[r];
        float* d_rgb = b.d_col_out.data() + 3 * j0;
        const float* rgb = b.col_out.data() + 3 * j0;
        compositeRayBackward(&b.sigma[s0], &b.dt[s0], rgb, n, C, g, &b.d_sigma[j0], d_rgb);
        if (distortion_scale > 0)
          distortionLoss(&b.sigma[s0], &b.dt[s0], &b.t[s0], n, distortion_scale, &b.d_sigma[j0]);
        if (sparsity_scale > 0)
          for (int64_t i = 0; i < n; ++i) b.d_sigma[j0 + i] += sparsity_scale * b.dt[s0 + i];
        for (int64_t i = 0; i < n; ++i) {
          // Through the sigmoid of the colour and the exponential of the density.
          for (int a = 0; a < 3; ++a) d_rgb[3 * i + a] *= rgb[3 * i + a] * (1 - rgb[3 * i + a]);
          b.d_sigma[j0 + i] *= b.sigma[s0 + i];
        }
        const float T = b.t_end[r];
        for (int a = 0; a < 3; ++a) b.bg_grad[3 * r + a] = T * g[a] * b.bg_slope[3 * r + a];
      },
      64);

  const int geo = density_mlp_.outputs();
  const int64_t blocks = (compacted + kBlock - 1) / kBlock;
  parallelFor(blocks, [&](int64_t k) {
    const int64_t s0 = k * kBlock, n = std::min<int64_t>(kBlock, compacted - s0);
    Eigen::Ref<MatrixXf> d_col_in = b.d_col_in.middleCols(s0, n);
    color_mlp_.backward(b.col_in.middleCols(s0, n), b.d_col_out.middleCols(s0, n), int(n), b.cws[k],
                        &d_col_in);
    b.d_geo.middleCols(s0, n) = b.d_col_in.middleCols(s0, n).topRows(geo);
    for (int64_t j = s0; j < s0 + n; ++j) b.d_geo(0, j) += b.d_sigma[j];
    Eigen::Ref<MatrixXf> d_enc = b.d_enc.middleCols(s0, n);
    density_mlp_.backward(b.enc_c.middleCols(s0, n), b.d_geo.middleCols(s0, n), int(n), b.dws[k],
                          &d_enc);
    // The encoding's gradient again with each level's features in a block of their own, so that
    // each level's backward reads one dense stream instead of 8 bytes of every sample's column.
    const int F = encoding_.features(), L = encoding_.levels();
    for (int l = 0; l < L; ++l) {
      float* out = &b.d_enc_levels[(size_t(l) * compacted + s0) * F];
      for (int64_t j = 0; j < n; ++j)
        for (int f = 0; f < F; ++f) out[j * F + f] = d_enc(l * F + f, j);
    }
  });
  // Weight gradients: block partial sums reduced in block order, in ranges over the cores.
  parallelFor(int64_t(mlp_grad_ranges_.size()), [&](int64_t i) {
    const GradientRange& r = mlp_grad_ranges_[size_t(i)];
    float* g = mlp_grad_[r.matrix].data();
    std::fill(g + r.begin, g + r.end, 0.f);
    for (int64_t k = 0; k < blocks; ++k) {
      const float* d = (r.density ? b.dws[k] : b.cws[k]).d_weights[size_t(r.layer)].data();
      for (int64_t e = r.begin; e < r.end; ++e) g[e] += d[e];
    }
  });
  double loss = 0;
  for (int64_t r = 0; r < rays; ++r) loss += b.ray_loss[r];
  return loss / (3.0 * double(rays));
}

void CpuTrainer::applyUpdates(int64_t rays, int64_t compacted, double lr) {
  RayBatch& b = batch_;
  const uint32_t step = uint32_t(iteration_ + 1);
  const bool poses =
      config_.refine_poses && iteration_ >= int(config_.pose_start_fraction * config_.iterations);
  const int levels = encoding_.levels();
  const auto hash_start = std::chrono::steady_clock::now();
  AdamConfig adam;
  adam.learning_rate = lr;
  std::atomic<int64_t> updated{0};
  // The poses' gradient takes only the samples in the foreground cube (below): the others need
  // no position gradient, whose table reads are most of the backward's cost.
  if (poses)
    parallelFor(
        compacted,
        [&](int64_t j) { b.in_foreground[j] = OccupancyGrid::inForeground(&b.unit_c[3 * j]); },
        4096);
  // Each level's backward and then its Adam step in one task: the level's gradients are all in
  // once its own backward is done (levels share nothing), and the step then finds them, and the
  // parameters the position gradient read, still in cache.
  parallelFor(levels, [&](int64_t l) {
    if (l < active_levels_) {  // else not yet trained (coarse to fine)
      const int F = encoding_.features();
      encoding_.backwardLevel(
          int(l), b.unit_c.data(), compacted, &b.d_enc_levels[size_t(l) * compacted * F], F,
          hash_grad_.data(), touched_bits_[l].data(),
          poses ? &b.d_xyz[size_t(l) * 3 * compacted] : nullptr, b.in_foreground.data());
    }
    updated += hash_adam_.update(encoding_.parameters().data(), hash_grad_.data(),
                                 touched_bits_[l].data(), encoding_.levelSize(int(l)),
                                 encoding_.levelOffset(int(l)), adam, lr, step);
  });
  const auto hash_end = std::chrono::steady_clock::now();
  stats_.hash_entries_updated = updated;
  AdamConfig mlp = adam;
  mlp.weight_decay = config_.mlp_weight_decay;
  size_t wi = 0;
  for (Mlp* m : {&density_mlp_, &color_mlp_})
    for (MatrixXf& w : m->weights()) {
      mlp_adam_[wi].update(w.data(), mlp_grad_[wi].data(), w.size(), mlp, lr, step);
      ++wi;
    }
  std::fill(background_.grad.begin(), background_.grad.end(), 0.f);
  for (int64_t r = 0; r < rays; ++r)
    for (int k = 0; k < 4; ++k) {
      float* g = &background_.grad[3 * b.bg_index[4 * r + k]];
      for (int a = 0; a < 3; ++a) g[a] += b.bg_weight[4 * r + k] * b.bg_grad[3 * r + a];
    }
  background_.adam.update(background_.logits.data(), background_.grad.data(),
                          int64_t(background_.logits.size()), adam, lr, step);

  stats_.seconds_hash_backward += std::chrono::duration<double>(hash_end - hash_start).count();
  if (config_.learn_exposure) {
    const double exposure_lr = config_.exposure_learning_rate * lr / config_.learning_rate;
    stats_.mean_abs_log_exposure = corrections_.updateExposure(
        b.frame.data(), ray_exposure_grad_.data(), rays, adam, exposure_lr, step);
  }
  if (!poses) return;
  // Camera poses: x = o + t d, so dL/do = sum dL/dx and dL/dd = sum t dL/dx over a ray's
  // samples; a right-multiplied correction exp(w) and v in the camera frame then gives
  // dL/dw = d_cam x (R^T dL/dd) and dL/dv = R^T dL/do.
  // In the foreground cube d(unit)/dx = 1 / (2 side); the contracted outside is left out.
  const float inv_side = 0.5f / float(box_.side_m);
  parallelFor(
      rays,
      [&](int64_t r) {
        Eigen::Vector3f go = Eigen::Vector3f::Zero(), gd = Eigen::Vector3f::Zero();
        for (int64_t j = b.kept_offset[r]; j < b.kept_offset[r + 1]; ++j) {
          if (!b.in_foreground[j]) continue;
          Eigen::Vector3f gx = Eigen::Vector3f::Zero();
          for (int l = 0; l < active_levels_; ++l)
            gx += Eigen::Map<const Eigen::Vector3f>(&b.d_xyz[(size_t(l) * compacted + j) * 3]);
          gx *= inv_side;
          go += gx;
          gd += b.t[b.src[j]] * gx;
        }
        const Eigen::Matrix3f Rt = corrections_.pose(b.frame[r]).linear().transpose();
        const Eigen::Vector3f d_cam = Rt * Eigen::Map<const Eigen::Vector3f>(&b.dir[3 * r]);
        const Eigen::Vector3f gw = d_cam.cross(Rt * gd), gv = Rt * go;
        for (int a = 0; a < 3; ++a) {
          ray_pose_grad_[6 * r + a] = gw[a];
          ray_pose_grad_[6 * r + 3 + a] = gv[a];
        }
      },
      64);
  const double pose_lr = config_.pose_learning_rate * lr / config_.learning_rate;
  const FrameCorrections::PoseStats ps =
      corrections_.updatePoses(b.frame.data(), ray_pose_grad_.data(), rays, adam, pose_lr, step);
  stats_.mean_pose_correction_m = ps.mean_translation_m;
  stats_.mean_pose_correction_deg = ps.mean_rotation_deg;
}

void CpuTrainer::step() {
  const auto start = std::chrono::steady_clock::now();
  auto lap = [last = start]() mutable {
    const auto now = std::chrono::steady_clock::now();
    const double s = std::chrono::duration<double>(now - last).count();
    last = now;
    return s;
  };
  const int interval = config_.occupancy_interval;
  if (iteration_ > 0 && iteration_ % interval == 0) {
    // Early on, every cell is refreshed a few times so that empty space goes quickly; later a
    // random share of all cells plus a random share of the occupied ones.
    const int k = iteration_ / interval;
    updateOccupancy(iteration_ <= 16 * interval && (k & (k - 1)) == 0);
  }
  stats_.seconds_occupancy += lap();
  {
    const int L = encoding_.levels();
    const int start = std::clamp(config_.coarse_to_fine_start_levels, 1, L);
    const double span = config_.coarse_to_fine_fraction * config_.iterations;
    active_levels_ = start >= L || span <= 0
                         ? L
                         : std::min(L, start + int(double(L - start) * double(iteration_) / span));
  }
  const double lr = config_.learning_rate *
                    std::pow(config_.final_learning_rate_fraction,
                             double(iteration_) / double(std::max(1, config_.iterations)));
  int64_t rays = std::min<int64_t>(rays_per_batch_, batch_.ray_capacity);
  makeRays(rays);
  rays = marchBatch(batch_, rays, config_.max_samples_per_ray, occupancy_.minStep(),
                    config_.target_samples_per_ray);
  const int64_t samples = batch_.offset[rays];
  stats_.seconds_march += lap();
  parallelFor(encoding_.levels(), [&](int64_t l) {
    encodeLevel(int(l), batch_.unit.data(), samples, batch_.enc.data());
  });
  stats_.seconds_encode += lap();
  densityMlp(batch_, samples);
  stats_.seconds_density_mlp += lap();
  compact(batch_, rays);
  const int64_t compacted = batch_.kept_offset[rays];
  forwardColor(batch_, compacted);
  composite(batch_, rays);
  stats_.seconds_color += lap();
  const double loss = backward(rays, compacted);
  stats_.seconds_backward += lap();
  applyUpdates(rays, compacted, lr);
  stats_.seconds_adam += lap();

  // Rays per batch follow the samples per ray so that a batch stays near its sample budget.
  const double per_ray = std::max(1.0, double(samples) / double(std::max<int64_t>(1, rays)));
  rays_per_batch_ = std::clamp<int64_t>(int64_t(0.95 * config_.samples_per_batch / per_ray), 64,
                                        batch_.ray_capacity);
  ++iteration_;
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  stats_.iteration = iteration_;
  stats_.loss = loss;
  stats_.loss_ema = iteration_ == 1 ? loss : 0.95 * stats_.loss_ema + 0.05 * loss;
  stats_.psnr = -10.0 * std::log10(std::max(stats_.loss_ema, 1e-10));
  stats_.rays = int(rays);
  stats_.samples = samples;
  stats_.compacted = compacted;
  stats_.samples_per_second = double(samples) / std::max(seconds, 1e-9);
}

}  // namespace cpu

std::unique_ptr<RadianceFieldTrainer> makeCpuTrainer(const TrainerConfig& config, TrainingData data,
                                                     const SceneBox& box) {
  return std::make_unique<cpu::CpuTrainer>(config, std::move(data), box);
}

}  // namespace ngpmpc::recon
