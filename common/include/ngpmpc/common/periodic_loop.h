#pragma once
// A steady-period loop for the control thread: wakes on absolute CLOCK_MONOTONIC deadlines
// (clock_nanosleep TIMER_ABSTIME, so periods do not drift), measures the wake-up jitter, and
// counts deadline misses (a cycle that ends after its period; the loop then skips to the next
// period boundary instead of bursting to catch up). Nothing is allocated per cycle.

#include <cstdint>
#include <functional>
#include <string>

namespace ngpmpc {

struct LoopStats {
  uint64_t cycles = 0;
  uint64_t deadline_misses = 0;
  int64_t worst_jitter_ns = 0;   ///< latest wake-up after its scheduled time
  int64_t worst_compute_ns = 0;  ///< longest time from wake-up to the end of a cycle
  double mean_jitter_ns = 0;
};

class PeriodicLoop {
 public:
  explicit PeriodicLoop(double rate_hz);
  /// Calls `tick(scheduled_ns)` once per period on this thread until it returns false.
  void run(const std::function<bool(int64_t scheduled_ns)>& tick);
  const LoopStats& stats() const { return stats_; }
  int64_t periodNs() const { return period_ns_; }

 private:
  int64_t period_ns_;
  LoopStats stats_;
};

/// Puts the calling thread under SCHED_FIFO at `priority` (1..99) and locks memory. Empty when
/// done, else the reason (typically missing CAP_SYS_NICE); the loop still runs without it.
std::string makeRealtime(int priority);

}  // namespace ngpmpc
