#pragma once
// The SocketCAN transport: a raw CAN_RAW socket bound to one interface (can0, vcan0, ...), with
// error frames opted in (CAN_RAW_ERR_FILTER = CAN_ERR_MASK) so that bus-off and error-passive
// are seen and reported, non-blocking sends (a full transmit queue is a refused send, not a
// stall of the control loop), and kernel receive timestamps (SO_TIMESTAMPING, software
// receive time, converted to CLOCK_MONOTONIC).

#include <memory>
#include <string>

#include "ngpmpc/bus/can_transport.h"

namespace ngpmpc::bus {

/// Throws std::runtime_error naming the interface and the reason: no CAN support in the kernel
/// (socket(AF_CAN) fails), no such interface, or bind failure.
std::unique_ptr<CanTransport> openSocketCan(const std::string& interface_name);

}  // namespace ngpmpc::bus
