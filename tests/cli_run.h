#pragma once
// The tests' way of running the ngpmpc command line as a user does, and of reading what it
// wrote.

#include <sys/wait.h>

#include <Eigen/Core>
#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>

namespace ngpmpc::test {

struct CliResult {
  int status;          ///< the exit status, -1 when the command did not exit normally
  std::string output;  ///< stdout and stderr together
};

/// Runs `cli --quiet args` through the shell and collects its output.
inline CliResult runCli(const std::string& cli, const std::string& args) {
  const std::string cmd = cli + " --quiet " + args + " 2>&1";
  FILE* pipe = popen(cmd.c_str(), "r");
  CliResult r{-1, ""};
  if (!pipe) return r;
  std::array<char, 4096> buf;
  while (size_t n = fread(buf.data(), 1, buf.size(), pipe)) r.output.append(buf.data(), n);
  const int status = pclose(pipe);
  r.status = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

inline nlohmann::json readJson(const std::filesystem::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}

/// Camera centres of a transforms.json, by image file name.
inline std::map<std::string, Eigen::Vector3d> cameraCentres(const nlohmann::json& transforms) {
  std::map<std::string, Eigen::Vector3d> c;
  for (const auto& f : transforms["frames"]) {
    const auto& m = f["transform_matrix"];
    c[std::filesystem::path(std::string(f["file_path"])).filename().string()] =
        Eigen::Vector3d(double(m[0][3]), double(m[1][3]), double(m[2][3]));
  }
  return c;
}

}  // namespace ngpmpc::test
