#pragma once
// Command-line flags from a parameter table (ngpmpc/common/parameters.h): one flag per
// parameter, with its meaning and unit as help, its range as a check and its default shown.

#include <CLI/CLI.hpp>
#include <span>
#include <string>

#include "ngpmpc/common/parameters.h"

namespace ngpmpc::cli {

/// Adds the flags of `table` to `cmd`, writing into `options`, which must outlive the parse.
template <class Options>
void addParameterFlags(CLI::App* cmd, std::span<const Parameter<Options>> table, Options& options) {
  for (const Parameter<Options>& p : table) {
    const std::string help =
        std::string(p.meaning) + (*p.unit ? " (" + std::string(p.unit) + ")" : "");
    std::visit(
        [&](const auto& m) {
          using M = std::decay_t<decltype(m)>;
          if constexpr (std::is_same_v<M, ChoiceMember<Options>>) {
            const ChoiceMember<Options> choice = m;
            Options* o = &options;
            cmd->add_option_function<std::string>(
                   p.flag,
                   [o, choice](const std::string& v) {
                     for (size_t i = 0; i < choice.labels.size(); ++i)
                       if (v == choice.labels[i]) choice.set(*o, int(i));
                   },
                   help)
                ->check(CLI::IsMember(
                    std::vector<std::string>(choice.labels.begin(), choice.labels.end())))
                ->default_str(choice.labels.at(size_t(choice.get(options))));
          } else if constexpr (std::is_same_v<M, bool Options::*>) {
            cmd->add_option(p.flag, options.*m, help)->capture_default_str();
          } else if constexpr (std::is_same_v<M, int Options::*>) {
            cmd->add_option(p.flag, options.*m, help)
                ->check(CLI::Range(int64_t(p.lo), int64_t(p.hi)))
                ->capture_default_str();
          } else {
            cmd->add_option(p.flag, options.*m, help)
                ->check(CLI::Range(p.lo, p.hi))
                ->capture_default_str();
          }
        },
        p.member);
  }
}

}  // namespace ngpmpc::cli
