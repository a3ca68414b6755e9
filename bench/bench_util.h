#pragma once
// Helpers shared by the benchmark programs: the machine they ran on, and a wall clock.

#include <chrono>
#include <cstdio>
#include <fstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

namespace ngpmpc::bench {

inline std::string cpuModel() {
  std::ifstream in("/proc/cpuinfo");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("model name", 0) == 0) return line.substr(line.find(':') + 2);
  return "unknown CPU";
}

inline void printMachine(const char* program) {
  std::printf("# %s\n# machine: %s, %u hardware threads\n", program, cpuModel().c_str(),
              std::thread::hardware_concurrency());
}

template <class F>
double seconds(F&& f) {
  const auto start = std::chrono::steady_clock::now();
  f();
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

/// "name=v1,v2;name2=v3" as (name, values) pairs, in order; empty for a null or empty text.
inline std::vector<std::pair<std::string, std::vector<std::string>>> parameterList(
    const char* text) {
  std::vector<std::pair<std::string, std::vector<std::string>>> out;
  if (!text) return out;
  const std::string all = text;
  for (size_t at = 0; at < all.size();) {
    size_t end = all.find(';', at);
    if (end == std::string::npos) end = all.size();
    const std::string item = all.substr(at, end - at);
    at = end + 1;
    if (item.empty()) continue;
    const size_t eq = item.find('=');
    if (eq == std::string::npos || eq == 0 || eq + 1 == item.size())
      throw std::invalid_argument("expected name=value[,value...], got '" + item + "'");
    std::vector<std::string> values;
    for (size_t v = eq + 1; v <= item.size();) {
      size_t comma = item.find(',', v);
      if (comma == std::string::npos) comma = item.size();
      values.push_back(item.substr(v, comma - v));
      v = comma + 1;
    }
    out.emplace_back(item.substr(0, eq), values);
  }
  return out;
}

}  // namespace ngpmpc::bench
