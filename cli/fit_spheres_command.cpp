#include <cstdio>
#include <fstream>

#include "commands.h"
#include "ngpmpc/model/sphere_fit.h"
#include "ngpmpc/sim/mesh_shape.h"

namespace ngpmpc::cli {

Runner addFitSpheresCommand(CLI::App& app) {
  auto* cmd = app.add_subcommand("fit-spheres", "fit collision spheres to link capsules or meshes");
  struct Args {
    std::string capsules, out;
    double gap_m = 0.008;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("capsules", a->capsules, "YAML list of link capsules or meshes")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("--gap", a->gap_m, "largest distance a sphere may reach beyond the geometry (m)")
      ->check(CLI::Range(0.0005, 0.1));
  cmd->add_option("--out", a->out, "write the spheres block here (default: standard output)");
  return [a] {
    const auto capsules =
        model::readCapsules(a->capsules, [](const std::filesystem::path& p, double scale) {
          const sim::TriangleMesh m = sim::loadMeshFile(p, scale);
          std::vector<Eigen::Vector3d> v;
          for (const auto& x : m.vertices) v.push_back(x.cast<double>());
          return v;
        });
    const std::string yaml = model::sphereYaml(capsules, a->gap_m);
    if (a->out.empty()) {
      std::fputs(yaml.c_str(), stdout);
    } else {
      std::ofstream out(a->out);
      if (!out) throw std::runtime_error(a->out + ": cannot open for writing");
      out << yaml;
    }
  };
}

}  // namespace ngpmpc::cli
