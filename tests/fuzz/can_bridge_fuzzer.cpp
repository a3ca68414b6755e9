// libFuzzer target for the joint bus's receive path: any sequence of CAN frames goes through the
// codec's decoders, the E2E checks and the bridge's state machine (ngpmpc-bridge's handleFrame
// and drive cycles). Whatever arrives, a drive never leaves its position limits, never moves
// faster than its velocity limit, and nothing crashes or trips a sanitizer.
//
// Input: records of 12 bytes: identifier (2 bytes, little-endian, 11 bits used), length, a
// flags byte (bit 0: protect the payload with a correct E2E CRC so that the fuzzer reaches past
// the CRC check; bits 1-3: drive cycles to run after the frame), 8 data bytes.

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>

#include "ngpmpc/bridge/bridge.h"
#include "ngpmpc/bus/e2e.h"
#include "ngpmpc/bus/joint_bus.h"

namespace {

namespace bus = ngpmpc::bus;

class NullBus final : public bus::CanTransport {
 public:
  bool send(const can_frame& f) override {
    bus::JointStateMsg s;  // the bridge's own frames must decode
    if (bus::decode(f, &s) && !(std::isfinite(s.position_rad) && std::isfinite(s.velocity_rad_s)))
      std::abort();
    return true;
  }
  bus::ReceiveStatus receive(bus::ReceivedFrame*, int64_t) override {
    return bus::ReceiveStatus::kTimeout;
  }
  bus::BusState state() const override { return bus::BusState::kErrorActive; }
  bus::TransportCounters counters() const override { return {}; }
  const std::string& name() const override { return name_; }

 private:
  std::string name_ = "fuzz";
};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  NullBus nullbus;
  std::vector<ngpmpc::bridge::DriveLimits> limits(bus::kJoints, {-2.8, 2.8, 2.0, 10.0});
  std::vector<double> q0(bus::kJoints, 0.1);
  ngpmpc::bridge::Bridge bridge(nullbus, limits, q0, {});
  int64_t now = 1'000'000'000;
  bridge.cycle(now);
  for (size_t at = 0; at + 12 <= size; at += 12) {
    const uint8_t* r = data + at;
    can_frame f{};
    f.can_id = (uint32_t(r[0]) | uint32_t(r[1]) << 8) & 0x7ff;
    f.len = r[2] % 9;
    std::memcpy(f.data, r + 4, 8);
    if (r[3] & 1) bus::e2eProtect(f.can_id, f.data[1] & 0x0f, f.data);
    // Every decoder on every frame: none may read past the frame or misbehave.
    bus::JointCommandMsg c;
    bus::JointStateMsg s;
    bus::DriveControlMsg d;
    bus::EmergencyStopMsg e;
    bus::ClearEmergencyStopMsg x;
    bus::HeartbeatMsg h;
    bus::DiagnosticsMsg g;
    (void)bus::decode(f, &c), (void)bus::decode(f, &s), (void)bus::decode(f, &d);
    (void)bus::decode(f, &e), (void)bus::decode(f, &x), (void)bus::decode(f, &h);
    (void)bus::decode(f, &g);
    bridge.handleFrame(f, now);
    for (int k = 0; k < ((r[3] >> 1) & 7); ++k) bridge.cycle(now += 1'000'000);
    for (int j = 0; j < bridge.joints(); ++j) {
      const double q = bridge.drive(j).position(), v = bridge.drive(j).velocity();
      if (!(q >= limits[j].lower_rad - 1e-9 && q <= limits[j].upper_rad + 1e-9)) std::abort();
      if (!(std::abs(v) <= limits[j].velocity_rad_s + 1e-9)) std::abort();
    }
  }
  return 0;
}
