#include "ngpmpc/common/clock.h"

#include <ctime>

namespace ngpmpc {

int64_t monotonicNs() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return int64_t(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

int64_t realtimeToMonotonicNs(int64_t realtime_ns) {
  timespec real;
  clock_gettime(CLOCK_REALTIME, &real);
  const int64_t now_real = int64_t(real.tv_sec) * 1'000'000'000 + real.tv_nsec;
  return monotonicNs() - (now_real - realtime_ns);
}

}  // namespace ngpmpc
