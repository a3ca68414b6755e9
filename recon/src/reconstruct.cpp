#include "ngpmpc/recon/reconstruct.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <stdexcept>

#include <unistd.h>

#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/recon/saved_field.h"

namespace ngpmpc::recon {
namespace {

using Clock = std::chrono::steady_clock;
double since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

}  // namespace

std::optional<Eigen::AlignedBox3d> datasetWorkspace(const ScanDataset& d) {
  if (!d.extra.is_object() || !d.extra.contains("workspace")) return std::nullopt;
  const nlohmann::json& w = d.extra["workspace"];
  auto vec = [&](const char* key) {
    if (!w.contains(key) || !w[key].is_array() || w[key].size() != 3)
      throw std::runtime_error(std::string("ngpmpc.workspace.") + key + ": must be 3 numbers");
    Eigen::Vector3d v;
    for (int a = 0; a < 3; ++a) {
      if (!w[key][a].is_number())
        throw std::runtime_error(std::string("ngpmpc.workspace.") + key + ": must be 3 numbers");
      v[a] = w[key][a].get<double>();
    }
    return v;
  };
  return Eigen::AlignedBox3d(vec("min"), vec("max"));
}

double heldOutPsnr(const RadianceFieldTrainer& field, const CameraIntrinsics& k,
                   const std::vector<TrainingView>& views, int stride) {
  double se = 0;
  int64_t count = 0;
  for (const TrainingView& v : views) {
    std::vector<float> o, d, target;
    for (int y = stride / 2; y < k.height; y += stride)
      for (int x = stride / 2; x < k.width; x += stride) {
        const Eigen::Vector3d dir =
            v.T_base_camera.linear() * k.ray(Eigen::Vector2d(x + 0.5, y + 0.5)).normalized();
        const cv::Vec3b px = v.rgb.at<cv::Vec3b>(y, x);
        for (int a = 0; a < 3; ++a) {
          o.push_back(float(v.T_base_camera.translation()[a]));
          d.push_back(float(dir[a]));
          target.push_back(float(px[a]) / 255.f);
        }
      }
    std::vector<float> rgb(o.size());
    field.render(o.data(), d.data(), int64_t(o.size() / 3), rgb.data(), nullptr);
    for (size_t i = 0; i < rgb.size(); ++i) {
      const double e = std::clamp(rgb[i], 0.f, 1.f) - target[i];
      se += e * e;
    }
    count += int64_t(rgb.size());
  }
  return count ? -10.0 * std::log10(std::max(se / double(count), 1e-12)) : 0.0;
}

GridSpec esdfGridSpec(const ReconstructOptions& o, const Eigen::AlignedBox3d& workspace) {
  return o.esdf_voxel_m > 0
             ? GridSpec::covering(workspace.min() - Eigen::Vector3d::Constant(o.esdf_padding_m),
                                  workspace.max() + Eigen::Vector3d::Constant(o.esdf_padding_m),
                                  o.esdf_voxel_m)
             : GridSpec::cellCentres(workspace.min(), workspace.max(),
                                     Eigen::Vector3i(300, 250, 90));
}

std::string MemoryEstimate::describe() const {
  const auto gib = [](uint64_t b) {
    char t[32];
    std::snprintf(t, sizeof t, "%.2f GiB", double(b) / double(1ull << 30));
    return std::string(t);
  };
  return gib(total()) + " (trainer " + gib(trainer_bytes) + ", frames " + gib(frames_bytes) +
         ", density grid of " + std::to_string(density_voxels) + " voxels " + gib(density_bytes) +
         ", ESDF of " + std::to_string(esdf_values) + " values " + gib(esdf_bytes) + ")";
}

int frameDownscale(const ReconstructOptions& o, size_t frames, int width, int height) {
  if (o.downscale > 0) return o.downscale;
  int factor = 1;
  const auto bytes = [&](int f) { return double(frames) * (width / f) * (height / f) * 3; };
  constexpr int kMin = CameraIntrinsics::kMinSide;
  while (bytes(factor) > double(o.frame_memory_bytes) && width / (factor + 1) >= kMin &&
         height / (factor + 1) >= kMin)
    ++factor;
  return factor;
}

MemoryEstimate estimateMemory(const ReconstructOptions& o, const Eigen::AlignedBox3d& workspace,
                              size_t frames, int width, int height) {
  // Measured (reconstruct.h): 1 GiB of trainer at the default 16 levels x 2^19 x 2 features,
  // scaling with the table; 1.25 bytes per decoded byte of frames (the views and the work arrays
  // of their size); 12 bytes per density voxel and per ESDF value (the grids and the work arrays
  // of the stages beside them).
  MemoryEstimate m;
  const HashEncodingConfig& h = o.trainer.hash;
  const double table = double(h.levels) * double(1ull << h.log2_table_size) * h.features_per_level;
  m.trainer_bytes = uint64_t(double(1ull << 30) * table / (16.0 * (1 << 19) * 2));
  const int f = frameDownscale(o, frames, width, height);
  m.frames_bytes = uint64_t(1.25 * double(frames) * (width / f) * (height / f) * 3);
  const GridSpec esdf = esdfGridSpec(o, workspace);
  const GridSpec density = densityGridSpec(esdf, workspace, o.extraction);
  m.density_voxels = uint64_t(density.dims.x()) * density.dims.y() * density.dims.z();
  m.esdf_values = uint64_t(esdf.dims.x()) * esdf.dims.y() * esdf.dims.z();
  m.density_bytes = 12 * m.density_voxels;
  m.esdf_bytes = 12 * m.esdf_values;
  return m;
}

nlohmann::json reconstruct(const std::filesystem::path& transforms_json,
                           const ReconstructOptions& o, const std::filesystem::path& out_dir,
                           const StepCallback& on_step, const StageCallback& on_stage) {
  validate(o.extraction);  // before the minutes of training, not after
  const auto start = Clock::now();
  nlohmann::json report;
  nlohmann::json timings;

  auto t0 = Clock::now();
  const ScanDataset dataset = readTransformsJson(transforms_json);
  std::optional<Eigen::AlignedBox3d> workspace = o.workspace;
  if (!workspace) workspace = datasetWorkspace(dataset);
  if (!workspace)
    throw std::runtime_error(transforms_json.string() +
                             ": no workspace: pass --workspace or add ngpmpc.workspace");
  if (!(workspace->sizes().array() > 0).all())
    throw std::runtime_error("workspace: max must exceed min on every axis");
  const CameraIntrinsics& full = dataset.intrinsics;
  const int downscale = frameDownscale(o, dataset.frames.size(), full.width, full.height);
  if (downscale > 1)
    std::fprintf(
        stderr, "frames: %zu images of %dx%d read at 1/%d (%dx%d)%s\n", dataset.frames.size(),
        full.width, full.height, downscale, full.width / downscale, full.height / downscale,
        o.downscale > 0
            ? " as asked (--downscale)"
            : (" to fit the frame budget of " + std::to_string(o.frame_memory_bytes >> 20) + " MiB")
                  .c_str());
  TrainingData all = loadTrainingData(transforms_json, dataset, downscale);
  TrainingData train{all.intrinsics, {}};
  std::vector<TrainingView> held_out;
  const int every = o.holdout_every;
  for (size_t n = 0; n < all.views.size(); ++n) {
    const bool hold =
        every > 0 && all.views.size() >= size_t(2 * every) && int(n % size_t(every)) == every / 2;
    (hold ? held_out : train.views).push_back(std::move(all.views[n]));
  }
  timings["load_s"] = since(t0);
  // Before the minutes of training: a job that cannot fit this machine is an error now, with
  // the part that does not fit, not a swap storm or an OOM kill at the extraction.
  const MemoryEstimate memory =
      estimateMemory(o, *workspace, dataset.frames.size(), full.width, full.height);
  const uint64_t physical = uint64_t(::sysconf(_SC_PHYS_PAGES)) * uint64_t(::sysconf(_SC_PAGESIZE));
  if (memory.total() > physical)
    throw std::runtime_error(
        "memory: the reconstruction would need about " + memory.describe() +
        ", more than this machine's " + std::to_string(physical >> 20) +
        " MiB; use a coarser --mesh-voxel or --esdf-voxel, or a larger --downscale");
  report["memory_estimate_bytes"] = memory.total();
  report["downscale"] = downscale;
  report["image_size"] = {all.intrinsics.width, all.intrinsics.height};
  std::filesystem::create_directories(out_dir);

  // Train.
  t0 = Clock::now();
  const SceneBox box = SceneBox::aroundWorkspace(*workspace);
  const std::vector<std::string> names = [&] {
    std::vector<std::string> v;
    for (const TrainingView& tv : train.views) v.push_back(tv.name);
    return v;
  }();
  const CameraIntrinsics camera = train.intrinsics;
  std::unique_ptr<RadianceFieldTrainer> trainer = makeCpuTrainer(o.trainer, std::move(train), box);
  double samples = 0;
  int done = 0;
  {
    Progress progress("train", o.trainer.iterations, "it");
    for (int it = 0; it < o.trainer.iterations; ++it) {
      trainer->step();
      const TrainingStats& s = trainer->stats();
      samples += double(s.samples);
      done = it + 1;
      if (it % 10 == 0 || it + 1 == o.trainer.iterations) {
        char status[160];
        std::snprintf(status, sizeof status,
                      "loss %.5f  psnr %.2f dB  %d rays x %.0f samples  occupied %.1f%%  %.0f k "
                      "samples/s",
                      s.loss_ema, s.psnr, s.rays, double(s.samples) / std::max(1, s.rays),
                      100 * s.occupied_share, s.samples_per_second / 1e3);
        progress.setStatus(status);
      }
      progress.set(done);
      if (on_step && !on_step(s)) break;
    }
    progress.finish();
  }
  const double train_s = since(t0);
  timings["train_s"] = train_s;
  const TrainingStats& stats = trainer->stats();

  t0 = Clock::now();
  if (on_stage) on_stage("held_out_psnr");
  const double psnr = held_out.empty() ? std::nan("") : heldOutPsnr(*trainer, camera, held_out, 4);
  timings["held_out_psnr_s"] = since(t0);

  // Geometry: the density, then the extraction chain on it (extractGeometry's two halves, with a
  // stage boundary between them).
  const GridSpec esdf_spec = esdfGridSpec(o, *workspace);
  validate(o.extraction);  // before the density is sampled
  if (on_stage) on_stage("density");
  t0 = Clock::now();
  DenseGrid density = sampleDensity(*trainer, densityGridSpec(esdf_spec, *workspace, o.extraction));
  const double density_s = since(t0);
  if (!o.save_field_dir.empty()) {
    saveField(o.save_field_dir, density, dataset, trainer->refinedPoses());
    report["saved_field"] = o.save_field_dir.string();
  }
  if (on_stage) on_stage("extraction");
  ExtractionResult geo = extractFromDensity(std::move(density), camera, trainer->refinedPoses(),
                                            esdf_spec, *workspace, o.extraction);
  geo.seconds_density += density_s;
  if (on_stage) on_stage("writing");
  timings["density_s"] = geo.seconds_density;
  timings["mesh_s"] = geo.seconds_mesh;
  timings["visibility_s"] = geo.seconds_visibility;
  timings["floaters_s"] = geo.seconds_floaters;
  timings["esdf_s"] = geo.seconds_esdf;

  t0 = Clock::now();
  writePly(out_dir / "mesh.ply", geo.mesh);
  writeEsdfVdb(out_dir / "esdf.vdb", geo.esdf);
  writeDenseGrid(out_dir / "esdf.esdf", geo.esdf);
  timings["write_s"] = since(t0);
  timings["total_s"] = since(start);

  report["format"] = "ngpmpc-reconstruction/1";
  report["dataset"] = transforms_json.string();
  report["trainer"] = "cpu";
  report["settings"] = o.trainer.toJson();
  report["settings"]["iterations_done"] = done;
  report["extraction"] = parametersToJson(extractionParameters(), o.extraction);
  report["workspace"] = {
      {"min", {workspace->min().x(), workspace->min().y(), workspace->min().z()}},
      {"max", {workspace->max().x(), workspace->max().y(), workspace->max().z()}}};
  report["esdf_grid"] = {
      {"origin", {esdf_spec.origin_m.x(), esdf_spec.origin_m.y(), esdf_spec.origin_m.z()}},
      {"voxel",
       {esdf_spec.voxel_size_m.x(), esdf_spec.voxel_size_m.y(), esdf_spec.voxel_size_m.z()}},
      {"dims", {esdf_spec.dims.x(), esdf_spec.dims.y(), esdf_spec.dims.z()}}};
  report["frames"] = {{"train", names.size()}, {"held_out", held_out.size()}};
  report["timings"] = timings;
  report["final_loss"] = stats.loss_ema;
  report["train_psnr_db"] = stats.psnr;
  report["held_out_psnr_db"] = std::isfinite(psnr) ? nlohmann::json(psnr) : nlohmann::json();
  report["mean_samples_per_second"] = samples / std::max(train_s, 1e-9);
  report["occupied_share"] = stats.occupied_share;
  report["pose_refinement"] = {{"enabled", o.trainer.refine_poses},
                               {"mean_correction_mm", 1e3 * stats.mean_pose_correction_m},
                               {"mean_correction_deg", stats.mean_pose_correction_deg}};
  report["exposure"] = {{"enabled", o.trainer.learn_exposure},
                        {"mean_abs_log_gain", stats.mean_abs_log_exposure}};
  report["mesh"] = {{"vertices", geo.mesh.vertices.size()},
                    {"triangles", geo.mesh.triangles.size()},
                    {"open_boundary_edge_share_in_workspace", geo.open_edge_share}};
  report["unobserved_share"] =
      geo.density_voxels ? double(geo.unobserved_voxels) / double(geo.density_voxels) : 0.0;
  report["speck_share"] =
      geo.density_voxels ? double(geo.speck_voxels) / double(geo.density_voxels) : 0.0;
  report["haze_share"] =
      geo.density_voxels ? double(geo.haze_voxels) / double(geo.density_voxels) : 0.0;
  report["table_plane"] = {{"found", geo.table.found},
                           {"z_m", {geo.table.a, geo.table.b, geo.table.c}},
                           {"support", geo.table.support},
                           {"rms_m", geo.table.rms_m},
                           {"columns_flattened", geo.table_columns}};
  report["roof_fill_share"] =
      geo.density_voxels ? double(geo.roof_voxels) / double(geo.density_voxels) : 0.0;
  report["floor_share"] =
      geo.density_voxels ? double(geo.floor_voxels) / double(geo.density_voxels) : 0.0;
  report["floater_share"] =
      geo.density_voxels ? double(geo.floater_voxels) / double(geo.density_voxels) : 0.0;
  {
    std::ofstream out(out_dir / "report.json");
    out << report.dump(2) << "\n";
    out.close();  // a full disk shows at the last flush
    if (!out) throw std::runtime_error((out_dir / "report.json").string() + ": write failed");
  }
  return report;
}

}  // namespace ngpmpc::recon
