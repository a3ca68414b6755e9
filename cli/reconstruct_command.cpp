#include <cstdio>
#include <sstream>

#include "commands.h"
#include "ngpmpc/recon/reconstruct.h"
#include "parameter_flags.h"

namespace ngpmpc::cli {

Runner addReconstructCommand(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "reconstruct",
      "offline NGP: posed RGB images to OUT/mesh.ply, OUT/esdf.vdb, OUT/report.json");
  struct Args {
    std::string transforms, out, workspace, save_field;
    recon::ReconstructOptions o;
    bool no_pose_refinement = false;
  };
  auto a = std::make_shared<Args>();
  recon::TrainerConfig& t = a->o.trainer;
  cmd->add_option("transforms", a->transforms, "DIR/transforms.json")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("--out", a->out, "output folder")->required();
  cmd->add_option(
      "--workspace", a->workspace,
      "xmin,ymin,zmin,xmax,ymax,zmax in metres, or auto: the region the cameras look at in "
      "common (default: the dataset's ngpmpc.workspace)");
  cmd->add_option_function<double>(
         "--scale", [a](double s) { a->o.scale = s; },
         "metres per unit of the dataset's positions (data with no metric scale, e.g. COLMAP's)")
      ->check(CLI::Range(1e-6, 1e6));
  cmd->add_option("--max-grid-voxels", a->o.max_grid_voxels,
                  "most voxels of the density grid (and an --esdf-voxel grid): a larger box gets "
                  "a coarser voxel, stated on stderr")
      ->check(CLI::Range(uint64_t(1000), uint64_t(1) << 34))
      ->capture_default_str();
  addParameterFlags(cmd, recon::trainerParameters(), t);
  addParameterFlags(cmd, recon::hashEncodingParameters(), t.hash);
  cmd->add_flag("--no-pose-refinement", a->no_pose_refinement,
                "keep the given camera poses (as --refine-poses false)");
  cmd->add_option("--seed", t.seed, "seed of the trainer's initialisation and rays")
      ->capture_default_str();
  addParameterFlags(cmd, recon::extractionParameters(), a->o.extraction);
  cmd->add_option("--esdf-voxel", a->o.esdf_voxel_m,
                  "ESDF voxel (m); default: the 300 x 250 x 90 metric grid of the workspace")
      ->check(CLI::Range(0.0005, 0.5));
  cmd->add_option("--esdf-padding", a->o.esdf_padding_m,
                  "with --esdf-voxel: grow the ESDF grid beyond the workspace (m)")
      ->check(CLI::Range(0.0, 1.0));
  cmd->add_option("--holdout-every", a->o.holdout_every,
                  "hold out every n-th frame for PSNR (0: train on all)")
      ->check(CLI::Range(0, 1000))
      ->capture_default_str();
  cmd->add_option("--downscale", a->o.downscale,
                  "read the images reduced by this factor (0: only as far as needed to fit "
                  "--frame-memory-mib)")
      ->check(CLI::Range(0, recon::ReconstructOptions::kMaxDownscale))
      ->capture_default_str();
  cmd->add_option_function<uint64_t>(
         "--frame-memory-mib", [a](uint64_t mib) { a->o.frame_memory_bytes = mib << 20; },
         "budget of the decoded frames with --downscale 0 (default 1024)")
      ->check(CLI::Range(uint64_t(16), uint64_t(1) << 20));
  cmd->add_option("--save-field", a->save_field,
                  "also save the trained density grid and refined poses in this folder "
                  "(density.esdf, poses.json), to score extraction variants without training");
  return [a] {
    recon::ReconstructOptions o = a->o;
    o.save_field_dir = a->save_field;
    if (a->no_pose_refinement) o.trainer.refine_poses = false;
    if (o.esdf_padding_m > 0 && o.esdf_voxel_m <= 0)
      throw std::runtime_error("--esdf-padding needs --esdf-voxel");
    if (a->workspace == "auto") {
      o.auto_workspace = true;
    } else if (!a->workspace.empty()) {
      std::stringstream ss(a->workspace);
      double v[6];
      char comma;
      for (int i = 0; i < 6; ++i)
        if (!(ss >> v[i]) || (i < 5 && !(ss >> comma)))
          throw std::runtime_error("--workspace: expected xmin,ymin,zmin,xmax,ymax,zmax or auto");
      o.workspace =
          Eigen::AlignedBox3d(Eigen::Vector3d(v[0], v[1], v[2]), Eigen::Vector3d(v[3], v[4], v[5]));
    }
    if (const std::string e = o.trainer.validate(); !e.empty())
      throw std::runtime_error("trainer settings: " + e);
    const nlohmann::json r = recon::reconstruct(a->transforms, o, a->out);
    std::printf(
        "reconstructed %d frames in %.1f s (train %.1f s): loss %.5f, held-out PSNR %s dB, mesh "
        "%zu "
        "triangles, open edges %.4f %%, unobserved %.2f %% -> %s\n",
        int(r["frames"]["train"]), double(r["timings"]["total_s"]), double(r["timings"]["train_s"]),
        double(r["final_loss"]),
        r["held_out_psnr_db"].is_null() ? "n/a" : r["held_out_psnr_db"].dump().substr(0, 5).c_str(),
        size_t(r["mesh"]["triangles"]),
        100.0 * double(r["mesh"]["open_boundary_edge_share_in_workspace"]),
        100.0 * double(r["unobserved_share"]), a->out.c_str());
    const nlohmann::json& t = r["table_plane"];
    const nlohmann::json& w = r["workspace"];
    const double cx = 0.5 * (double(w["min"][0]) + double(w["max"][0])),
                 cy = 0.5 * (double(w["min"][1]) + double(w["max"][1]));
    if (bool(t["found"]))
      std::printf(
          "table plane: z = %.2f mm at the workspace's centre, %.0f %% of the columns "
          "within 2.5 mm, %d columns put on it\n",
          1e3 * (double(t["z_m"][0]) + double(t["z_m"][1]) * cx + double(t["z_m"][2]) * cy),
          100.0 * double(t["support"]), int(t["columns_flattened"]));
    else if (o.extraction.table_layer_m > 0 && bool(r["table_rules_applied"]) &&
             o.extraction.surface == recon::SurfaceSource::kDensity)
      std::printf(
          "table plane: not found (fewer than 20 %% of the columns agree); the density "
          "threshold's surface is kept\n");
  };
}

}  // namespace ngpmpc::cli
