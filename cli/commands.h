#pragma once
// Subcommands of the `ngpmpc` program. Each registers itself on the app and runs when chosen;
// a command reports bad input by throwing std::runtime_error with a one-line reason.

#include <CLI/CLI.hpp>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>

namespace ngpmpc::cli {

using Runner = std::function<void()>;

/// Adds the subcommand and returns the function to run if it is selected.
Runner addRenderCommand(CLI::App& app);
Runner addGtEsdfCommand(CLI::App& app);
Runner addEvalEsdfCommand(CLI::App& app);
Runner addDemoCommand(CLI::App& app);
Runner addFitSpheresCommand(CLI::App& app);
Runner addEvalControlCommand(CLI::App& app);
Runner addReconstructCommand(CLI::App& app);
Runner addBoardViewsCommand(CLI::App& app);
Runner addMakeSceneCommand(CLI::App& app);
Runner addEvalSuiteCommand(CLI::App& app);
Runner addAblateCommand(CLI::App& app);
Runner addColmapCommand(CLI::App& app);

/// The YCB meshes of the shared data folder beside the source tree.
std::filesystem::path defaultYcbDir();

/// A JSON file of an earlier step; errors name the file (and `missing_hint` when it is absent).
nlohmann::json readJsonFile(const std::filesystem::path& path,
                            const std::string& missing_hint = "");

}  // namespace ngpmpc::cli
