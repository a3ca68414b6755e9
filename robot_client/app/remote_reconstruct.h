#pragma once
#include <CLI/CLI.hpp>
#include <functional>

namespace ngpmpc::robot {
/// Adds `reconstruct`; the returned runner returns -1 when that subcommand was not chosen.
std::function<int()> addRemoteReconstructCommand(CLI::App& app);
}  // namespace ngpmpc::robot
