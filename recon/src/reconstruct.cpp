#include "ngpmpc/recon/reconstruct.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <stdexcept>

#include <unistd.h>

#include <Eigen/Eigenvalues>
#include <cstring>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "ngpmpc/common/colmap_model.h"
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

FoundWorkspace findWorkspace(const ScanDataset& d, const std::vector<Eigen::Vector3d>& points) {
  FoundWorkspace found;
  if (d.frames.empty()) throw std::runtime_error("workspace auto: no frames");
  std::vector<Eigen::Vector3d> centres, axes;
  for (const ScanFrame& f : d.frames) {
    centres.push_back(f.T_base_camera.translation());
    axes.push_back(f.T_base_camera.linear().col(2).normalized());  // OpenCV: +z looks ahead
  }
  // The point nearest every optical axis: sum (I - a a^T) (c - o) = 0.
  Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
  Eigen::Vector3d b = Eigen::Vector3d::Zero(), mean_o = Eigen::Vector3d::Zero(),
                  mean_a = Eigen::Vector3d::Zero();
  for (size_t n = 0; n < centres.size(); ++n) {
    const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() - axes[n] * axes[n].transpose();
    A += P;
    b += P * centres[n];
    mean_o += centres[n];
    mean_a += axes[n];
  }
  mean_o /= double(centres.size());
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(A);
  Eigen::Vector3d c;
  std::vector<double> spread;
  for (const Eigen::Vector3d& o : centres) spread.push_back((o - mean_o).norm());
  std::nth_element(spread.begin(), spread.begin() + long(spread.size() / 2), spread.end());
  const double median_spread = spread[spread.size() / 2];
  // Axes that cross: the smallest eigenvalue of A is well above 0. Nearly parallel ones (all
  // cameras facing one way) leave it near 0 along their common direction.
  if (eig.eigenvalues()[0] > 1e-2 * eig.eigenvalues()[2] && centres.size() >= 2) {
    c = A.ldlt().solve(b);
    found.how = "the point nearest the " + std::to_string(centres.size()) + " optical axes";
  } else {
    c = mean_o + std::max(median_spread, 1e-3) * mean_a.normalized();
    found.how =
        "the cameras' centroid moved ahead by their spread (the optical axes are "
        "nearly parallel)";
  }
  std::vector<double> distance;
  for (const Eigen::Vector3d& o : centres) distance.push_back((o - c).norm());
  std::nth_element(distance.begin(), distance.begin() + long(distance.size() / 2), distance.end());
  const CameraIntrinsics& k = d.intrinsics;
  const double half_fov =
      std::min(std::atan(0.5 * k.width / k.fx), std::atan(0.5 * k.height / k.fy));
  const double half = std::max(distance[distance.size() / 2] * std::tan(half_fov), 1e-3);
  found.box =
      Eigen::AlignedBox3d(c - Eigen::Vector3d::Constant(half), c + Eigen::Vector3d::Constant(half));
  found.how += ", half side " + std::to_string(half) +
               " (median camera distance x tan of half "
               "the narrower field of view)";
  // Sparse points, where the data has them, say where the scene is inside that view: the 2nd
  // to 98th percentile on each axis of those within twice the half side, grown by a tenth.
  std::vector<Eigen::Vector3d> near;
  for (const Eigen::Vector3d& p : points)
    if (((p - c).array().abs() <= 2 * half).all()) near.push_back(p);
  if (near.size() >= 20) {
    Eigen::Vector3d lo, hi;
    for (int a = 0; a < 3; ++a) {
      std::vector<double> v;
      for (const Eigen::Vector3d& p : near) v.push_back(p[a]);
      std::sort(v.begin(), v.end());
      lo[a] = v[size_t(0.02 * double(v.size() - 1))];
      hi[a] = v[size_t(0.98 * double(v.size() - 1))];
    }
    const Eigen::Vector3d grow = 0.1 * (hi - lo).cwiseMax(Eigen::Vector3d::Constant(1e-3));
    found.box = Eigen::AlignedBox3d(lo - grow, hi + grow);
    found.how += "; the 2-98 % range of the " + std::to_string(near.size()) +
                 " sparse points within it, grown by 10 %";
  }
  if (d.ngp_box) {
    const Eigen::AlignedBox3d clipped = found.box.intersection(*d.ngp_box);
    if (!clipped.isEmpty() && (clipped.sizes().array() > 0).all()) {
      found.box = clipped;
      found.how += ", clipped to instant-ngp's aabb_scale box";
    }
  }
  return found;
}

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

cv::Mat renderView(const RadianceFieldTrainer& field, const CameraIntrinsics& k,
                   const Eigen::Isometry3d& T_base_camera, int stride) {
  const int cols = (k.width - stride / 2 + stride - 1) / stride,
            rows = (k.height - stride / 2 + stride - 1) / stride;
  std::vector<float> o, d;
  for (int y = stride / 2; y < k.height; y += stride)
    for (int x = stride / 2; x < k.width; x += stride) {
      const Eigen::Vector3d dir =
          T_base_camera.linear() * k.ray(Eigen::Vector2d(x + 0.5, y + 0.5)).normalized();
      for (int a = 0; a < 3; ++a) {
        o.push_back(float(T_base_camera.translation()[a]));
        d.push_back(float(dir[a]));
      }
    }
  std::vector<float> rgb(o.size());
  field.render(o.data(), d.data(), int64_t(o.size() / 3), rgb.data(), nullptr);
  cv::Mat image(rows, cols, CV_32FC3);
  std::memcpy(image.ptr<float>(), rgb.data(), rgb.size() * sizeof(float));
  return image;
}

double heldOutPsnr(const RadianceFieldTrainer& field, const CameraIntrinsics& k,
                   const std::vector<TrainingView>& views, int stride) {
  double se = 0;
  int64_t count = 0;
  for (const TrainingView& v : views) {
    const cv::Mat image = renderView(field, k, v.T_base_camera, stride);
    for (int r = 0; r < image.rows; ++r)
      for (int c = 0; c < image.cols; ++c) {
        const cv::Vec3f px = image.at<cv::Vec3f>(r, c);
        const cv::Vec3b truth =
            v.rgb.at<cv::Vec3b>(stride / 2 + r * stride, stride / 2 + c * stride);
        for (int a = 0; a < 3; ++a) {
          const double e = std::clamp(px[a], 0.f, 1.f) - truth[a] / 255.0;
          se += e * e;
        }
      }
    count += 3 * int64_t(image.total());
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

std::vector<std::string> applyGridBudget(ReconstructOptions& o,
                                         const Eigen::AlignedBox3d& workspace) {
  std::vector<std::string> said;
  const uint64_t budget = std::max<uint64_t>(o.max_grid_voxels, 1000);
  char line[320];
  const auto voxels = [](const GridSpec& g) { return double(g.size()); };
  if (o.esdf_voxel_m > 0) {
    const double before = o.esdf_voxel_m;
    while (voxels(esdfGridSpec(o, workspace)) > double(budget))
      o.esdf_voxel_m *= 1.01 * std::cbrt(voxels(esdfGridSpec(o, workspace)) / double(budget));
    if (o.esdf_voxel_m != before) {
      std::snprintf(line, sizeof line,
                    "ESDF grid: %.1f mm voxels would be over the budget of %.0f M voxels "
                    "(--max-grid-voxels): %.1f mm voxels, %.1f M of them",
                    1e3 * before, double(budget) / 1e6, 1e3 * o.esdf_voxel_m,
                    voxels(esdfGridSpec(o, workspace)) / 1e6);
      said.push_back(line);
    }
  }
  const GridSpec esdf = esdfGridSpec(o, workspace);
  ExtractionOptions& x = o.extraction;
  const double before = x.mesh_voxel_m;
  const double asked = voxels(densityGridSpec(esdf, workspace, x));
  while (voxels(densityGridSpec(esdf, workspace, x)) > double(budget))
    x.mesh_voxel_m *=
        1.01 * std::cbrt(voxels(densityGridSpec(esdf, workspace, x)) / double(budget));
  if (x.mesh_voxel_m != before) {
    const Eigen::Vector3d size = workspace.sizes();
    std::snprintf(line, sizeof line,
                  "density grid: the %.2f x %.2f x %.2f workspace at the %.1f mm mesh voxel "
                  "would be %.0f M voxels, over the budget of %.0f M (--max-grid-voxels): mesh "
                  "voxel %.1f mm, %.1f M voxels",
                  size.x(), size.y(), size.z(), 1e3 * before, asked / 1e6, double(budget) / 1e6,
                  1e3 * x.mesh_voxel_m, voxels(densityGridSpec(esdf, workspace, x)) / 1e6);
    said.push_back(line);
  }
  return said;
}

nlohmann::json stagesToJson(const std::vector<StageReport>& stages) {
  nlohmann::json out = nlohmann::json::array();
  for (const StageReport& st : stages)
    out.push_back({{"name", st.name},
                   {"seconds", st.seconds},
                   {"voxels_freed", st.freed},
                   {"voxels_made_solid", st.made_solid}});
  return out;
}

std::string stagesLine(const std::vector<StageReport>& stages) {
  std::string line = "extraction stages:";
  for (const StageReport& st : stages) {
    char part[160];
    std::snprintf(part, sizeof part, "%s %s -%lld +%lld (%.1f s)", line.back() == ':' ? "" : ",",
                  st.name.c_str(), static_cast<long long>(st.freed),
                  static_cast<long long>(st.made_solid), st.seconds);
    line += part;
  }
  return line;
}

nlohmann::json reconstruct(const std::filesystem::path& transforms_json,
                           const ReconstructOptions& options, const std::filesystem::path& out_dir,
                           const StepCallback& on_step, const StageCallback& on_stage) {
  ReconstructOptions o = options;  // the grid budget and the table rules may adjust it
  validate(o.extraction);          // before the minutes of training, not after
  const auto start = Clock::now();
  nlohmann::json report;
  nlohmann::json timings;

  auto t0 = Clock::now();
  ScanDataset dataset = readTransformsJson(transforms_json);
  if (o.scale) {
    if (!(*o.scale > 0 && std::isfinite(*o.scale)))
      throw std::runtime_error("scale: must be a positive number of metres per unit (got " +
                               std::to_string(*o.scale) + ")");
    for (ScanFrame& f : dataset.frames) f.T_base_camera.translation() *= *o.scale;
    if (dataset.ngp_box)
      dataset.ngp_box =
          Eigen::AlignedBox3d(dataset.ngp_box->min() * *o.scale, dataset.ngp_box->max() * *o.scale);
  }
  std::optional<Eigen::AlignedBox3d> workspace = o.workspace;
  std::string workspace_source = workspace ? "given" : "dataset";
  if (o.auto_workspace) {
    std::vector<Eigen::Vector3d> points;
    if (!dataset.ply_file_path.empty()) {
      const std::filesystem::path ply = transforms_json.parent_path() / dataset.ply_file_path;
      if (std::filesystem::exists(ply)) {
        points = readPointsPly(ply);
        if (o.scale)
          for (Eigen::Vector3d& p : points) p *= *o.scale;
      } else {
        std::fprintf(stderr,
                     "warning: ply_file_path %s does not exist; the workspace comes from "
                     "the cameras alone\n",
                     ply.c_str());
      }
    }
    const FoundWorkspace found = findWorkspace(dataset, points);
    workspace = found.box;
    workspace_source = "auto: " + found.how;
    const Eigen::Vector3d a = found.box.min(), b = found.box.max();
    std::fprintf(stderr, "workspace auto: [%.3f, %.3f] x [%.3f, %.3f] x [%.3f, %.3f] from %s\n",
                 a.x(), b.x(), a.y(), b.y(), a.z(), b.z(), found.how.c_str());
  }
  if (!workspace) workspace = datasetWorkspace(dataset);
  if (!workspace)
    throw std::runtime_error(
        transforms_json.string() +
        ": no workspace: pass --workspace xmin,ymin,zmin,xmax,ymax,zmax or --workspace auto, or "
        "add ngpmpc.workspace");
  if (!(workspace->sizes().array() > 0).all())
    throw std::runtime_error("workspace: max must exceed min on every axis");
  // The rules that assume a table need data known to stand on one: ngpmpc's own scans (metric,
  // with their workspace on the table) or a box given by hand on metric data.
  // Metric: ngpmpc's own scans, a scale given, or poses put in metres (ngpmpc colmap
  // --align-to or --board write units "metres").
  const bool metric = datasetWorkspace(dataset).has_value() || o.scale.has_value() ||
                      dataset.extra.value("units", "") == "metres";
  std::vector<std::string> notes;
  if (o.extraction.table_rules == TableRules::kOn && (o.auto_workspace || !metric)) {
    o.extraction.table_rules = TableRules::kIfFound;
    notes.push_back(std::string("extraction: ") +
                    (o.auto_workspace
                         ? "the workspace was found automatically"
                         : "the data has no metric scale (no ngpmpc block, no --scale)") +
                    ", so the table rules (table plane, roof fill, bottom-face specks, "
                    "workspace floor) apply only if a table plane is found");
  }
  // Data with no metric scale (COLMAP's units, a NeRF scene's) is scaled so that its workspace
  // has the size of a tabletop one: every length and density default (the 2 mm mesh voxel, the
  // 50/m threshold, the 2 cm haze radius, ...) was chosen at that size, and the field's densities
  // scale with the inverse of the box it is trained in. The outputs are in these nominal metres;
  // report.json says the factor (data units = output / nominal_scale).
  double nominal_scale = 1;
  if (!metric) {
    nominal_scale = ReconstructOptions::kNominalWorkspaceSide_m / workspace->sizes().maxCoeff();
    for (ScanFrame& f : dataset.frames) f.T_base_camera.translation() *= nominal_scale;
    *workspace =
        Eigen::AlignedBox3d(workspace->min() * nominal_scale, workspace->max() * nominal_scale);
    char line[240];
    std::snprintf(line, sizeof line,
                  "units: the data has no metric scale (no ngpmpc block, no --scale): scaled by "
                  "%.6g so that its workspace's longest side is %.2f nominal metres; the outputs "
                  "are in that frame",
                  nominal_scale, ReconstructOptions::kNominalWorkspaceSide_m);
    notes.push_back(line);
  }
  report["nominal_scale"] = metric ? nlohmann::json() : nlohmann::json(nominal_scale);
  for (const std::string& line : applyGridBudget(o, *workspace)) notes.push_back(line);
  for (const std::string& line : notes) std::fprintf(stderr, "%s\n", line.c_str());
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
  TrainingData train;
  train.intrinsics = all.intrinsics;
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
  report["notes"] = notes;
  report["skipped_frames"] = all.skipped_frames;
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
  if (!held_out.empty()) {
    // The first held-out view beside its photo, at half resolution: how the field looks from a
    // view it was not trained on.
    t0 = Clock::now();
    const TrainingView& v = held_out.front();
    cv::Mat render = renderView(*trainer, camera, v.T_base_camera, 2), out8, photo, pair;
    render.convertTo(out8, CV_8UC3, 255.0);
    cv::resize(v.rgb, photo, out8.size(), 0, 0, cv::INTER_AREA);
    cv::hconcat(photo, out8, pair);
    cv::cvtColor(pair, pair, cv::COLOR_RGB2BGR);
    if (!cv::imwrite((out_dir / "held_out.png").string(), pair))
      throw std::runtime_error((out_dir / "held_out.png").string() + ": write failed");
    report["held_out_image"] = {{"file", "held_out.png"}, {"view", v.name}};
    timings["held_out_image_s"] = since(t0);
  }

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
  if (o.extraction.table_rules == TableRules::kIfFound &&
      o.extraction.surface == SurfaceSource::kDensity && !geo.table_rules_applied) {
    const std::string line =
        "table plane: not found: the table rules (table plane, roof fill, bottom-face specks, "
        "workspace floor) are off";
    std::fprintf(stderr, "%s\n", line.c_str());
    report["notes"].push_back(line);
  }
  // An empty map is a failed reconstruction, never a successful one: the robot would take the
  // whole workspace as free. (The ESDF is the distance to this mesh: no mesh, no surface.)
  if (geo.mesh.triangles.empty()) {
    char text[400];
    std::snprintf(text, sizeof text,
                  "extraction: no surface in the workspace (mesh of 0 triangles): no density "
                  "reached %g/m there after %d training steps (held-out PSNR %s dB). Check that "
                  "the workspace covers the scene (--workspace) and the density threshold "
                  "(--density-threshold)",
                  o.extraction.density_threshold, done,
                  std::isfinite(psnr) ? std::to_string(psnr).substr(0, 5).c_str() : "n/a");
    throw std::runtime_error(text);
  }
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
      {"max", {workspace->max().x(), workspace->max().y(), workspace->max().z()}},
      {"source", workspace_source}};
  report["scale"] = o.scale ? nlohmann::json(*o.scale) : nlohmann::json();
  report["metric"] = metric;
  if (dataset.extra.contains("alignment")) report["alignment"] = dataset.extra["alignment"];
  report["table_rules_applied"] = geo.table_rules_applied;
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
                           {"columns_flattened", geo.table_columns},
                           {"flattened_onto", geo.table_from_floor ? "workspace floor" : "fit"}};
  {
    // What each stage of the chain changed, and its time (also on stderr).
    std::fprintf(stderr, "%s\n", stagesLine(geo.stages).c_str());
    report["extraction_stages"] = stagesToJson(geo.stages);
  }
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
