#pragma once
// A progress line with rate and ETA for long work, on standard error. On a terminal it
// rewrites one line at most 5 times a second; otherwise it prints a line every few seconds.
// Thread-safe: workers may call `advance` concurrently.

#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace ngpmpc {

class Progress {
 public:
  Progress(std::string label, int64_t total, std::string unit = "");
  ~Progress();
  void advance(int64_t n = 1);
  void set(int64_t done);
  /// Extra text shown after the counts (for example "loss 0.012").
  void setStatus(std::string status);
  /// Prints the final line with the elapsed time. Called by the destructor if not called.
  void finish();
  double elapsedSeconds() const;
  static void setEnabled(bool enabled);

 private:
  void print(bool final);
  std::string label_, unit_, status_;
  int64_t total_;
  std::atomic<int64_t> done_{0};
  std::chrono::steady_clock::time_point start_, last_print_;
  std::mutex mutex_;
  bool tty_ = false, finished_ = false;
};

}  // namespace ngpmpc
