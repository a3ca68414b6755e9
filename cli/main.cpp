// ngpmpc: the command-line entry point (DESIGN.md, "Command-line contract").

#include <tbb/global_control.h>

#include <cstdio>
#include <fstream>
#include <memory>
#include <stdexcept>
#include <vector>

#include "commands.h"
#include "ngpmpc/common/progress.h"

namespace ngpmpc::cli {

nlohmann::json readJsonFile(const std::filesystem::path& path, const std::string& missing_hint) {
  std::ifstream in(path);
  if (!in)
    throw std::runtime_error(path.string() + ": missing" +
                             (missing_hint.empty() ? "" : " (" + missing_hint + ")"));
  try {
    return nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error(path.string() + ": not valid JSON (" + e.what() + ")");
  }
}

}  // namespace ngpmpc::cli

int main(int argc, char** argv) {
  std::setvbuf(stdout, nullptr, _IOLBF, 0);  // keep results and progress lines in order
  CLI::App app{"ngpmpc: RGB-only tabletop reconstruction and collision-free arm control"};
  app.require_subcommand(1);
  int threads = 0;
  bool quiet = false;
  app.add_option("--threads", threads, "worker threads (default: all cores)")
      ->check(CLI::Range(0, 1024));
  app.add_flag("--quiet", quiet, "no progress lines");
  std::vector<std::pair<CLI::App*, ngpmpc::cli::Runner>> commands;
  auto add = [&](ngpmpc::cli::Runner (*f)(CLI::App&)) {
    const size_t before = app.get_subcommands({}).size();
    ngpmpc::cli::Runner run = f(app);
    commands.emplace_back(app.get_subcommands({})[before], run);
  };
  add(&ngpmpc::cli::addRenderCommand);
  add(&ngpmpc::cli::addGtEsdfCommand);
  add(&ngpmpc::cli::addReconstructCommand);
  add(&ngpmpc::cli::addBoardViewsCommand);
  add(&ngpmpc::cli::addEvalEsdfCommand);
  add(&ngpmpc::cli::addDemoCommand);
  add(&ngpmpc::cli::addFitSpheresCommand);
  add(&ngpmpc::cli::addEvalControlCommand);
  add(&ngpmpc::cli::addMakeSceneCommand);
  add(&ngpmpc::cli::addEvalSuiteCommand);
  add(&ngpmpc::cli::addAblateCommand);
  add(&ngpmpc::cli::addColmapCommand);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  ngpmpc::Progress::setEnabled(!quiet);
  std::unique_ptr<tbb::global_control> limit;
  if (threads > 0)
    limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism,
                                                  size_t(threads));
  for (auto& [sub, run] : commands) {
    if (!sub->parsed()) continue;
    try {
      run();
      return 0;
    } catch (const std::exception& e) {
      std::fprintf(stderr, "ngpmpc %s: error: %s\n", sub->get_name().c_str(), e.what());
      return 1;
    }
  }
  return 2;
}
