#include "ngpmpc/common/periodic_loop.h"

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>

#include <cerrno>
#include <cstring>
#include <ctime>
#include <stdexcept>

#include "ngpmpc/common/clock.h"

namespace ngpmpc {

PeriodicLoop::PeriodicLoop(double rate_hz) {
  if (!(rate_hz >= 1 && rate_hz <= 10000))
    throw std::invalid_argument("control rate must be within [1, 10000] Hz, got " +
                                std::to_string(rate_hz));
  period_ns_ = int64_t(1e9 / rate_hz);
}

void PeriodicLoop::run(const std::function<bool(int64_t)>& tick) {
  int64_t scheduled = monotonicNs() + period_ns_;
  double jitter_sum = 0;
  for (;;) {
    timespec ts{time_t(scheduled / 1'000'000'000), long(scheduled % 1'000'000'000)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
    }
    const int64_t woke = monotonicNs();
    const int64_t jitter = woke - scheduled;
    stats_.worst_jitter_ns = std::max(stats_.worst_jitter_ns, jitter);
    jitter_sum += double(jitter);
    ++stats_.cycles;
    stats_.mean_jitter_ns = jitter_sum / double(stats_.cycles);
    const bool more = tick(scheduled);
    const int64_t done = monotonicNs();
    stats_.worst_compute_ns = std::max(stats_.worst_compute_ns, done - woke);
    if (!more) return;
    scheduled += period_ns_;
    if (done > scheduled) {  // missed: go on at the next boundary after now
      ++stats_.deadline_misses;
      scheduled += ((done - scheduled) / period_ns_ + 1) * period_ns_;
    }
  }
}

std::string makeRealtime(int priority) {
  sched_param p{};
  p.sched_priority = priority;
  if (int e = pthread_setschedparam(pthread_self(), SCHED_FIFO, &p); e != 0)
    return std::string("SCHED_FIFO priority ") + std::to_string(priority) + ": " + strerror(e);
  if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) return std::string("mlockall: ") + strerror(errno);
  return {};
}

}  // namespace ngpmpc
