#include "ngpmpc/bus/can_transport.h"

#include <linux/can/error.h>

#include <ctime>
#include <stdexcept>

#include "ngpmpc/bus/mock_bus.h"
#include "ngpmpc/bus/socketcan.h"

namespace ngpmpc::bus {

const char* toString(BusState s) {
  switch (s) {
    case BusState::kErrorActive:
      return "error-active";
    case BusState::kErrorPassive:
      return "error-passive";
    case BusState::kBusOff:
      return "bus-off";
  }
  return "?";
}

BusState nextBusState(BusState current, const can_frame& f) {
  if (!(f.can_id & CAN_ERR_FLAG)) return current;
  if (f.can_id & CAN_ERR_BUSOFF) return BusState::kBusOff;
  if (f.can_id & CAN_ERR_RESTARTED) return BusState::kErrorActive;
  if (f.can_id & CAN_ERR_CRTL) {
    const uint8_t crtl = f.data[1];
    if (crtl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)) return BusState::kErrorPassive;
    if (crtl & CAN_ERR_CRTL_ACTIVE) return BusState::kErrorActive;
  }
  return current;
}

std::unique_ptr<CanTransport> openTransport(const std::string& spec) {
  const size_t colon = spec.find(':');
  const std::string kind = spec.substr(0, colon);
  const std::string name = colon == std::string::npos ? "" : spec.substr(colon + 1);
  try {
    if (kind == "mock") return openMockBus(name);
    if (kind == "socketcan") return openSocketCan(name);
  } catch (const std::exception& e) {
    throw std::runtime_error("bus '" + spec + "': " + e.what());
  }
  throw std::runtime_error("bus '" + spec +
                           "': expected socketcan:IFNAME (for example socketcan:can0) or "
                           "mock:NAME");
}

}  // namespace ngpmpc::bus
