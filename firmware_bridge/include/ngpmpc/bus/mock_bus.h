#pragma once
// The mock bus: a user-space CAN bus between processes on one machine, for machines without
// CAN sockets (this one, CI). It carries `struct can_frame` exactly, with vcan semantics: every
// frame reaches every other endpoint (not its sender), in per-sender order, and an endpoint sees
// the frames sent after it joined.
//
// How: a ring of 4096 slots in a POSIX shared-memory file (/dev/shm/ngpmpc-mockbus-NAME).
// Senders claim a slot with an atomic counter and publish it with a per-slot sequence number
// (a seqlock); readers follow with their own cursor and sleep on a futex in the ring's header.
// A sender held up between claiming and publishing (descheduled) leaves a hole: after 5 ms
// readers go on past it and deliver its frame when it is published (per-sender order holds: the
// held sender publishes nothing else meanwhile); a sender killed there loses that one frame,
// counted as an overrun after 2 s. A reader that falls a whole ring behind loses the oldest
// frames and counts an overrun. Written
// here because no packaged library offers a multi-process CAN bus without a kernel module.
//
// Fault injection (set by any process, for the whole bus, through MockBusFaults): drop,
// corruption (one payload bit flipped, so the frame's own E2E check must catch it) and
// duplication rates decided by the sender, a fixed delivery delay, a bus-off period (every send
// refused, error frames CAN_ERR_BUSOFF then CAN_ERR_RESTARTED to every endpoint) and a
// partition period (every frame lost).

#include <string>

#include "ngpmpc/bus/can_transport.h"

namespace ngpmpc::bus {

struct MockBusFaults {
  double drop_rate = 0, corrupt_rate = 0, duplicate_rate = 0;  ///< 0..1 each
  double delay_ms = 0;                                         ///< 0..1000
  /// Empty when valid, else the field and its limit.
  std::string validate() const;
};

struct MockBusStats {
  uint64_t published = 0, dropped = 0, corrupted = 0, duplicated = 0, partitioned = 0,
           refused_bus_off = 0;
};

/// Bus names: 1 to 64 of [A-Za-z0-9_-]. Throws std::invalid_argument otherwise.
void validateMockBusName(const std::string& name);

/// Joins (creating if needed) mock bus `name`. Throws std::runtime_error on failure.
std::unique_ptr<CanTransport> openMockBus(const std::string& name);

/// Fault control of a bus from any process (it joins the bus's memory, not as an endpoint).
class MockBusControl {
 public:
  explicit MockBusControl(const std::string& name);
  ~MockBusControl();
  MockBusControl(const MockBusControl&) = delete;
  MockBusControl& operator=(const MockBusControl&) = delete;
  /// Throws std::invalid_argument naming the field when `faults` is invalid.
  void setFaults(const MockBusFaults& faults);
  /// Every send refused for `duration_ms` from now (bus off), then the bus restarts.
  void busOff(double duration_ms);
  /// Every frame lost for `duration_ms` from now.
  void partition(double duration_ms);
  MockBusStats stats() const;
  /// Removes the bus's memory file (endpoints still open keep working on their mapping).
  static void unlink(const std::string& name);

 private:
  struct Mapping;
  Mapping* map_;
};

}  // namespace ngpmpc::bus
