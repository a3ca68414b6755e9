#pragma once
// The process's clocks: CLOCK_MONOTONIC for every deadline, period and staleness test, and the
// conversion of kernel CLOCK_REALTIME timestamps (sockets, V4L2 buffers) onto it.

#include <cstdint>

namespace ngpmpc {

/// CLOCK_MONOTONIC now, in nanoseconds.
int64_t monotonicNs();

/// A CLOCK_REALTIME time (kernel timestamps of sockets and cameras) on CLOCK_MONOTONIC, by the
/// offset between the two clocks now.
int64_t realtimeToMonotonicNs(int64_t realtime_ns);

}  // namespace ngpmpc
