#include "ngpmpc/common/progress.h"

#include <unistd.h>

#include <cstdio>

namespace ngpmpc {
namespace {
std::atomic<bool> g_enabled{true};

std::string formatSeconds(double s) {
  char buf[32];
  if (s < 60)
    std::snprintf(buf, sizeof(buf), "%.1fs", s);
  else if (s < 3600)
    std::snprintf(buf, sizeof(buf), "%dm%02ds", int(s) / 60, int(s) % 60);
  else
    std::snprintf(buf, sizeof(buf), "%dh%02dm", int(s) / 3600, (int(s) % 3600) / 60);
  return buf;
}
}  // namespace

void Progress::setEnabled(bool enabled) { g_enabled = enabled; }

Progress::Progress(std::string label, int64_t total, std::string unit)
    : label_(std::move(label)),
      unit_(std::move(unit)),
      total_(total),
      start_(std::chrono::steady_clock::now()),
      last_print_(start_),
      tty_(isatty(2) != 0) {}

Progress::~Progress() { finish(); }

double Progress::elapsedSeconds() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

void Progress::advance(int64_t n) {
  done_ += n;
  print(false);
}

void Progress::set(int64_t done) {
  done_ = done;
  print(false);
}

void Progress::setStatus(std::string status) {
  std::lock_guard<std::mutex> lock(mutex_);
  status_ = std::move(status);
}

void Progress::finish() { print(true); }

void Progress::print(bool final) {
  if (!g_enabled) return;
  const auto now = std::chrono::steady_clock::now();
  std::unique_lock<std::mutex> lock(mutex_, std::defer_lock);
  if (final) {
    lock.lock();
    if (finished_) return;
    finished_ = true;
  } else {
    if (!lock.try_lock() || finished_) return;
    const double since = std::chrono::duration<double>(now - last_print_).count();
    if (since < (tty_ ? 0.2 : 5.0)) return;
  }
  last_print_ = now;
  const double elapsed = std::chrono::duration<double>(now - start_).count();
  const int64_t done = std::min<int64_t>(done_.load(), total_);
  const double frac = total_ > 0 ? double(done) / double(total_) : 1.0;
  char line[256];
  if (final) {
    std::snprintf(line, sizeof(line), "%s: %lld/%lld %s done in %s", label_.c_str(),
                  (long long)done, (long long)total_, unit_.c_str(),
                  formatSeconds(elapsed).c_str());
  } else {
    const double eta = frac > 0 ? elapsed * (1 - frac) / frac : 0;
    std::snprintf(line, sizeof(line), "%s: %5.1f%% %lld/%lld %s, %s elapsed, ETA %s",
                  label_.c_str(), 100 * frac, (long long)done, (long long)total_, unit_.c_str(),
                  formatSeconds(elapsed).c_str(), formatSeconds(eta).c_str());
  }
  std::string text = line;
  if (!status_.empty()) text += "  " + status_;
  if (tty_)
    std::fprintf(stderr, "\r\033[K%s%s", text.c_str(), final ? "\n" : "");
  else
    std::fprintf(stderr, "%s\n", text.c_str());
  std::fflush(stderr);
}

}  // namespace ngpmpc
