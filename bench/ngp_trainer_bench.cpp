// Trainer throughput: samples per second through a whole training step (ray marching, hash
// encoding, both MLPs forward and backward, compositing, sparse Adam, pose gradients), beside a
// dense GEMM rate measured in the same run, on a rendered bundled scene.
//
//   ngp_trainer_bench [--scan DIR/transforms.json] [--warmup N] [--steps N] [--threads N]
//                     [--mlp-bf16 on|off]

#include <tbb/global_control.h>
#include <tbb/parallel_for.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <memory>

#include "bench_util.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/recon/reconstruct.h"
#include "ngpmpc/recon/trainer.h"
#include "ngpmpc/sim/scan_render.h"

using namespace ngpmpc;

namespace {

// The MLP layer shape: 64 x 64 weights times 64 x 262144 activations, split over the cores.
double gemmGflops() {
  const int n = 262144, block = 4096;
  const recon::MatrixXf w = recon::MatrixXf::Random(64, 64);
  const recon::MatrixXf x = recon::MatrixXf::Random(64, n);
  recon::MatrixXf y(64, n);
  auto run = [&] {
    tbb::parallel_for(0, n / block, [&](int b) {
      y.middleCols(b * block, block).noalias() = w * x.middleCols(b * block, block);
    });
  };
  run();
  const int reps = 20;
  const double s = bench::seconds([&] {
    for (int r = 0; r < reps; ++r) run();
  });
  return 2.0 * 64 * 64 * double(n) * reps / s / 1e9;
}

// One thread through the colour MLP's shape (32 -> 64 -> 64 -> 3, blocks of 256 samples),
// forward and backward with the input gradient, as the trainer runs it: GFLOP/s of the
// multiply-adds, in float32 or on bfloat16 operands.
double mlpBlockGflops(bool bf16) {
  recon::Mlp mlp(32, 64, 2, 3, 7);
  mlp.setBfloat16(bf16);
  const int n = 256;
  recon::Mlp::Workspace ws = mlp.makeWorkspace(n);
  const recon::MatrixXf in = recon::MatrixXf::Random(32, n);
  const recon::MatrixXf d_out = recon::MatrixXf::Random(3, n) * 1e-3f;
  recon::MatrixXf out(3, n), d_in(32, n);
  Eigen::Ref<recon::MatrixXf> d_in_ref(d_in);
  auto pass = [&] {
    mlp.forward(in, out, n, ws);
    mlp.backward(in, d_out, n, ws, &d_in_ref);
  };
  pass();
  const int reps = 2000;
  const double s = bench::seconds([&] {
    for (int r = 0; r < reps; ++r) pass();
  });
  const double macs = 64.0 * 32 + 64 * 64 + 3 * 64;  // per sample and product
  return 2.0 * 3 * macs * n * reps / s / 1e9;        // forward, weight and input gradients
}

}  // namespace

int main(int argc, char** argv) {
  std::string scan;
  int warmup = 300, steps = 100, threads = 0;
  recon::TrainerConfig config;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--scan"))
      scan = argv[i + 1];
    else if (!std::strcmp(argv[i], "--warmup"))
      warmup = std::atoi(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--steps"))
      steps = std::atoi(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--threads"))
      threads = std::atoi(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--mlp-bf16"))
      config.mlp_bf16 = !std::strcmp(argv[i + 1], "on");
  }
  std::unique_ptr<tbb::global_control> limit;
  if (threads > 0)
    limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism,
                                                  threads);
  bench::printMachine("ngp_trainer_bench");
  Progress::setEnabled(false);
  if (scan.empty()) {
    const std::filesystem::path dir = std::filesystem::temp_directory_path() / "ngp_bench_scan";
    const sim::Scene scene =
        sim::loadScene(std::string(NGPMPC_SOURCE_DIR) + "/sim/scenes/tabletop-1.json");
    sim::ScanRenderOptions ro;
    ro.views = 40;
    sim::renderScan(scene, ro, dir);
    scan = (dir / "transforms.json").string();
  }
  const ScanDataset dataset = readTransformsJson(scan);
  recon::TrainingData data = recon::loadTrainingData(scan, dataset);
  const auto ws = recon::datasetWorkspace(dataset);
  if (!ws) {
    std::fprintf(stderr, "%s: no ngpmpc.workspace\n", scan.c_str());
    return 1;
  }
  config.iterations = warmup + steps;
  auto trainer =
      recon::makeCpuTrainer(config, std::move(data), recon::SceneBox::aroundWorkspace(*ws));
  for (int i = 0; i < warmup; ++i) trainer->step();
  const recon::TrainingStats before = trainer->stats();
  double marched = 0, kept = 0, entries = 0;
  const double s = bench::seconds([&] {
    for (int i = 0; i < steps; ++i) {
      trainer->step();
      marched += double(trainer->stats().samples);
      kept += double(trainer->stats().compacted);
      entries += double(trainer->stats().hash_entries_updated);
    }
  });
  const double gflops = gemmGflops();
  std::printf("scan: %s, %d warm-up steps, %d timed steps, %d samples per batch, MLPs %s\n",
              scan.c_str(), warmup, steps, config.samples_per_batch,
              config.mlp_bf16 ? "bfloat16" : "float32");
  std::printf(
      "training step: %.1f ms, %.0f k samples/s marched, %.0f k samples/s kept after "
      "compaction (forward + backward)\n",
      1e3 * s / steps, marched / s / 1e3, kept / s / 1e3);
  const recon::TrainingStats& a = trainer->stats();
  std::printf(
      "per step (ms): occupancy %.1f, rays+march %.1f, encode %.1f, density MLP %.1f, "
      "compact+colour+composite %.1f, MLP backward %.1f, hash backward and Adam %.1f, "
      "MLP Adam+poses %.1f\n",
      1e3 * (a.seconds_occupancy - before.seconds_occupancy) / steps,
      1e3 * (a.seconds_march - before.seconds_march) / steps,
      1e3 * (a.seconds_encode - before.seconds_encode) / steps,
      1e3 * (a.seconds_density_mlp - before.seconds_density_mlp) / steps,
      1e3 * (a.seconds_color - before.seconds_color) / steps,
      1e3 * (a.seconds_backward - before.seconds_backward) / steps,
      1e3 * (a.seconds_hash_backward - before.seconds_hash_backward) / steps,
      1e3 *
          (a.seconds_adam - before.seconds_adam -
           (a.seconds_hash_backward - before.seconds_hash_backward)) /
          steps);
  // The work of a mean step, for the roofline (docs/BENCHMARKS.md): table rows read by the
  // encoding (8 corners per level and marched sample) and read-modify-written by its backward
  // (per kept sample), and the MLPs' multiply-adds: the density MLP forward on every marched
  // sample; on the kept ones the colour MLP forward and both backward (two products per layer).
  const recon::HashEncodingConfig& h = config.hash;
  const double in = h.levels * h.features_per_level, geo = config.geometry_features;
  const double dh = config.density_hidden, ch = config.color_hidden;
  const double density_macs = dh * in + geo * dh;
  const double color_macs = ch * (geo + 16) + (config.color_layers - 1) * ch * ch + 3 * ch;
  const double flops = 2 * (marched * density_macs + kept * (3 * color_macs + 2 * density_macs));
  std::printf(
      "work per step: %.0f marched and %.0f kept samples, %.2f M hash rows read and %.2f M "
      "written, %.2f GFLOP in the MLPs, %.2f M hash entries through sparse Adam\n",
      marched / steps, kept / steps, 8.0 * h.levels * marched / steps / 1e6,
      8.0 * h.levels * kept / steps / 1e6, flops / steps / 1e9, entries / steps / 1e6);
  std::printf("dense GEMM (64x64 by 64x262144, float, same run): %.1f GFLOP/s\n", gflops);
  const double mlp32 = mlpBlockGflops(false), mlp16 = mlpBlockGflops(true);
  std::printf(
      "colour MLP blocks, one thread (256 samples, forward and backward): %.1f GFLOP/s float32, "
      "%.1f GFLOP/s bfloat16 operands (%s)\n",
      mlp32, mlp16, recon::mlpBf16Instructions() ? "VDPBF16PS" : "emulated in float32");
  std::printf("train loss %.5f, psnr %.2f dB, occupied %.1f %% of cascade 0\n",
              trainer->stats().loss_ema, trainer->stats().psnr,
              100 * trainer->stats().occupied_share);
  return 0;
}
