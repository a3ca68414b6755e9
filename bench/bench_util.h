#pragma once
// Helpers shared by the benchmark programs: the machine they ran on, and a wall clock.

#include <chrono>
#include <cstdio>
#include <fstream>
#include <string>
#include <thread>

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

}  // namespace ngpmpc::bench
