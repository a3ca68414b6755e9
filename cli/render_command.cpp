#include <cstdio>
#include <sstream>

#include "commands.h"
#include "ngpmpc/common/progress.h"
#include "ngpmpc/sim/scan_render.h"

namespace ngpmpc::cli {

Runner addRenderCommand(CLI::App& app) {
  auto* cmd =
      app.add_subcommand("render", "render a synthetic scan of a scene (transforms.json + images)");
  struct Args {
    std::string scene, out, profile = "clean", trajectory = "wrist", distortion;
    int views = 120, width = 640, height = 480, spp = 4;
    double hfov_deg = 65.0;
    bool depth = false, true_poses = false;
    uint32_t seed = 1;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("scene", a->scene, "scene file (ngpmpc-scene/1)")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("--out", a->out, "output folder")->required();
  cmd->add_option("--profile", a->profile, "clean | realistic | hard (docs/RENDER_PROFILES.md)")
      ->check(CLI::IsMember({"clean", "realistic", "hard"}));
  cmd->add_option("--trajectory", a->trajectory, "wrist | orbit")
      ->check(CLI::IsMember({"wrist", "orbit"}));
  cmd->add_option("--views", a->views, "number of views")->check(CLI::Range(1, 10000));
  cmd->add_option("--width", a->width, "image width (px)")->check(CLI::Range(8, 8192));
  cmd->add_option("--height", a->height, "image height (px)")->check(CLI::Range(8, 8192));
  cmd->add_option("--hfov", a->hfov_deg, "horizontal field of view (degrees)")
      ->check(CLI::Range(10.0, 150.0));
  cmd->add_option("--distortion", a->distortion, "OpenCV distortion k1,k2,p1,p2[,k3]");
  cmd->add_option("--spp", a->spp, "colour samples per pixel (1, 4, 9 or 16)")
      ->check(CLI::IsMember({1, 4, 9, 16}));
  cmd->add_flag("--depth", a->depth, "also write 16-bit depth PNGs (millimetres)");
  cmd->add_flag("--true-poses", a->true_poses, "also write transforms_true.json with exact poses");
  cmd->add_option("--seed", a->seed, "seed for the trajectory and the realistic profile");
  return [a] {
    const sim::Scene scene = sim::loadScene(a->scene);
    sim::ScanRenderOptions o;
    o.profile = a->profile == "hard"        ? sim::ScanProfile::kHard
                : a->profile == "realistic" ? sim::ScanProfile::kRealistic
                                            : sim::ScanProfile::kClean;
    o.trajectory = a->trajectory;
    o.views = a->views;
    o.camera = CameraIntrinsics::fromFov(a->width, a->height, a->hfov_deg);
    if (!a->distortion.empty()) {
      std::vector<double> k;
      std::stringstream ss(a->distortion);
      std::string item;
      while (std::getline(ss, item, ',')) {
        try {
          k.push_back(std::stod(item));
        } catch (const std::exception&) {
          throw std::runtime_error("--distortion: \"" + item + "\" is not a number");
        }
      }
      if (k.size() != 4 && k.size() != 5)
        throw std::runtime_error(
            "--distortion: expected 4 or 5 comma-separated numbers (k1,k2,p1,p2[,k3])");
      o.camera.k1 = k[0];
      o.camera.k2 = k[1];
      o.camera.p1 = k[2];
      o.camera.p2 = k[3];
      if (k.size() == 5) o.camera.k3 = k[4];
      if (const std::string err = o.camera.validate(); !err.empty())
        throw std::runtime_error("--distortion: " + err);
    }
    o.write_depth = a->depth;
    o.write_true_poses = a->true_poses;
    o.seed = a->seed;
    o.render.samples_per_pixel = a->spp;
    Progress progress("render", a->views, "views");
    const sim::ScanRenderSummary s = sim::renderScan(scene, o, a->out, &progress);
    progress.finish();
    std::printf(
        "rendered %d views of %s (%s profile) to %s in %.1f s: %.2f views/s, %.1f Mrays/s\n",
        s.frames, scene.name.c_str(), a->profile.c_str(), a->out.c_str(), s.seconds,
        s.frames / s.seconds, s.rays_per_second / 1e6);
    if (o.profile != sim::ScanProfile::kClean)
      std::printf("pose error written into transforms.json: mean %.2f mm, %.3f deg\n",
                  1000 * s.mean_translation_error_m, s.mean_rotation_error_deg);
    if (s.ik_failures > 0)
      std::printf("%d view(s) beyond the arm's IK: written without encoder offsets\n",
                  s.ik_failures);
  };
}

}  // namespace ngpmpc::cli
