#pragma once
// One interface for every way to reach the joint bus: a SocketCAN interface (`socketcan:can0`,
// `socketcan:vcan0`) or the user-space mock bus (`mock:NAME`) for machines without CAN.
//
// Contract: `send` and `receive` never throw and never allocate; one thread may send while
// another receives. Timestamps are CLOCK_MONOTONIC nanoseconds, taken by the kernel at reception
// for SocketCAN and by the sender for the mock bus. Error frames (CAN_ERR_FLAG set) are handed to
// the caller like data frames, after they have updated `state()`.

#include <linux/can.h>

#include <cstdint>
#include <memory>
#include <string>

namespace ngpmpc::bus {

enum class BusState { kErrorActive, kErrorPassive, kBusOff };
const char* toString(BusState s);

/// The bus state after an error frame (CAN_ERR_FLAG) in state `current`; data frames leave it.
BusState nextBusState(BusState current, const can_frame& frame);

enum class ReceiveStatus { kFrame, kErrorFrame, kTimeout, kFailed };

struct ReceivedFrame {
  can_frame frame{};
  int64_t timestamp_ns = 0;  ///< CLOCK_MONOTONIC
};

struct TransportCounters {
  uint64_t sent = 0;
  uint64_t send_failed = 0;  ///< refused: bus off, transmit queue full, interface down
  uint64_t received = 0;
  uint64_t error_frames = 0;
  uint64_t overruns = 0;  ///< frames lost because this endpoint read too slowly
};

class CanTransport {
 public:
  virtual ~CanTransport() = default;
  /// Queues one frame for transmission. False when it was refused (see counters()).
  virtual bool send(const can_frame& frame) = 0;
  /// Waits until a frame arrives or CLOCK_MONOTONIC reaches `deadline_ns`.
  virtual ReceiveStatus receive(ReceivedFrame* out, int64_t deadline_ns) = 0;
  virtual BusState state() const = 0;
  virtual TransportCounters counters() const = 0;
  /// The spec it was opened with, for logs.
  virtual const std::string& name() const = 0;
};

/// Opens `spec`: `socketcan:IFNAME` or `mock:NAME`. Throws std::runtime_error that names the
/// spec and the reason (unknown kind, bad name, interface missing, no CAN in the kernel).
std::unique_ptr<CanTransport> openTransport(const std::string& spec);

}  // namespace ngpmpc::bus
