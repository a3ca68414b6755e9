#include <cstdio>

#include "commands.h"
#include "ngpmpc/sim/scene_generator.h"

namespace ngpmpc::cli {

std::filesystem::path defaultYcbDir() {
  return std::filesystem::path(NGPMPC_SOURCE_DIR) / ".." / "shared" / "data" / "ycb";
}

Runner addMakeSceneCommand(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "make-scene",
      "write a random tabletop scene (ngpmpc-scene/1), deterministic per seed; seeds 1-30 are "
      "the tuning set, 1001-1006 the validation set");
  struct Args {
    uint32_t seed = 1;
    std::string out, ycb_dir;
    int objects = 0;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("--seed", a->seed, "scene seed")->required();
  cmd->add_option("--out", a->out, "scene file to write (meshes go beside it)")->required();
  cmd->add_option("--objects", a->objects,
                  "placements to attempt (a stack or a gap pair counts once; default 6 to 9)")
      ->check(CLI::Range(1, 30));
  cmd->add_option("--ycb-dir", a->ycb_dir,
                  "folder of the YCB meshes (default: ../shared/data/ycb)");
  return [a] {
    sim::SceneGeneratorOptions o;
    o.seed = a->seed;
    o.objects = a->objects;
    o.ycb_dir = a->ycb_dir.empty() ? defaultYcbDir() : std::filesystem::path(a->ycb_dir);
    const sim::GeneratedScene g = sim::generateScene(o);
    sim::writeGeneratedScene(g, a->out);
    std::string features;
    for (const std::string& f : g.features) features += (features.empty() ? "" : ", ") + f;
    std::printf("wrote %s: %zu objects, %zu meshes; covers %s\n", a->out.c_str(),
                g.scene["objects"].size(), g.meshes.size(), features.c_str());
    if (g.dropped > 0)
      std::printf("%d placement(s) found no free spot and were left out\n", g.dropped);
  };
}

}  // namespace ngpmpc::cli
