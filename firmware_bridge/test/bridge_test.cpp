// The bridge's logic on a virtual clock: state machine, E2E checks, limit and jump checks,
// watchdog, emergency stop.

#include "ngpmpc/bridge/bridge.h"

#include <gtest/gtest.h>

#include <atomic>
#include <deque>
#include <mutex>
#include <thread>

#include "ngpmpc/common/clock.h"

namespace ngpmpc::bridge {
namespace {

using bus::DriveRequest;
using bus::DriveState;

// Captures what the bridge sends.
class CaptureBus final : public bus::CanTransport {
 public:
  bool send(const can_frame& f) override {
    sent.push_back(f);
    return true;
  }
  bus::ReceiveStatus receive(bus::ReceivedFrame*, int64_t) override {
    return bus::ReceiveStatus::kTimeout;
  }
  bus::BusState state() const override { return bus::BusState::kErrorActive; }
  bus::TransportCounters counters() const override { return {}; }
  const std::string& name() const override { return name_; }
  std::vector<can_frame> sent;
  std::string name_ = "capture";
};

std::vector<DriveLimits> limits() {
  return std::vector<DriveLimits>(7, DriveLimits{-2.0, 2.0, 2.0, 15.0});
}

struct Fixture : ::testing::Test {
  CaptureBus capture;
  std::vector<std::string> log;
  Bridge bridge{capture, limits(), std::vector<double>(7, 0.1), BridgeOptions{},
                [this](const std::string& l) { log.push_back(l); }};
  int64_t now = 1'000'000'000;
  uint8_t cmd_counter[7] = {};
  uint8_t control_counter = 0;

  void advance(double ms) {  // 1 kHz cycles
    for (int k = 0; k < int(ms); ++k) {
      now += 1'000'000;
      bridge.cycle(now);
    }
  }
  void control(DriveRequest r) {
    bus::DriveControlMsg m;
    m.request.fill(r);
    can_frame f;
    ASSERT_TRUE(bus::encode(m, control_counter++ % 15, &f));
    bridge.handleFrame(f, now);
  }
  void command(int j, double q, double v = 0) {
    can_frame f;
    ASSERT_TRUE(bus::encode(bus::JointCommandMsg{j, q, v}, cmd_counter[j], &f));
    cmd_counter[j] = (cmd_counter[j] + 1) % 15;
    bridge.handleFrame(f, now);
  }
  void commandAll(double q) {
    for (int j = 0; j < 7; ++j) command(j, q);
  }
  // The last state frame of joint j.
  bus::JointStateMsg lastState(int j) {
    for (auto it = capture.sent.rbegin(); it != capture.sent.rend(); ++it) {
      bus::JointStateMsg m;
      if (bus::decode(*it, &m) && m.joint == j) return m;
    }
    ADD_FAILURE() << "no state of joint " << j;
    return {};
  }
  void enable() {
    advance(1);
    control(DriveRequest::kEnable);
    for (int j = 0; j < 7; ++j) ASSERT_EQ(bridge.state(j), DriveState::kEnabled);
  }
};

TEST_F(Fixture, PublishesStatesAtTheStateRateAndHeartbeats) {
  advance(1000);
  int states = 0, heartbeats = 0, diagnostics = 0;
  for (const can_frame& f : capture.sent) {
    bus::JointStateMsg s;
    states += bus::decode(f, &s);
    heartbeats += (f.can_id == bus::kBridgeHeartbeatId);
    diagnostics += (f.can_id == bus::kBridgeDiagnosticsId);
  }
  EXPECT_NEAR(states, 7 * 200, 7);
  EXPECT_NEAR(heartbeats, 10, 1);
  EXPECT_NEAR(diagnostics, 10, 1);
  EXPECT_NEAR(lastState(3).position_rad, 0.1, 1e-5);
  EXPECT_EQ(lastState(3).state, DriveState::kDisabled);
  EXPECT_TRUE(lastState(3).holding);
}

TEST_F(Fixture, HeartbeatAndDiagnosticsCountersStepByOneThroughTheirWrap) {
  advance(30000);  // 300 of each: past the 8-bit wrap of a naive counter
  for (uint32_t id : {bus::kBridgeHeartbeatId, bus::kBridgeDiagnosticsId}) {
    bus::E2eChecker check;
    int frames = 0;
    for (const can_frame& f : capture.sent)
      if (f.can_id == id) {
        ++frames;
        const bus::E2eStatus st = check.check(id, f.data);
        ASSERT_TRUE(st == bus::E2eStatus::kOk) << "frame " << frames << ": " << bus::toString(st);
      }
    EXPECT_GE(frames, 299);
  }
}

TEST_F(Fixture, EnabledDrivesTrackCommands) {
  enable();
  for (int k = 0; k < 100; ++k) {  // a ramp to 0.3 rad, then holding there
    commandAll(std::min(0.3, 0.1 + 0.01 * k));
    advance(20);
  }
  EXPECT_NEAR(bridge.drive(0).position(), 0.3, 1e-4);
  EXPECT_EQ(bridge.counters().accepted_commands, 700u);
  EXPECT_EQ(bridge.state(6), DriveState::kEnabled);
}

TEST_F(Fixture, CommandsToDisabledDrivesAreIgnored) {
  advance(1);
  commandAll(0.3);
  advance(100);
  EXPECT_NEAR(bridge.drive(0).position(), 0.1, 1e-9);
  EXPECT_EQ(bridge.counters().ignored_commands, 7u);
}

TEST_F(Fixture, WatchdogHoldsAndDisablesWithinItsTimePlusBraking) {
  enable();
  // Moving at speed towards a far target.
  double q = 0.1;
  for (int k = 0; k < 40; ++k) {
    q += 0.03;
    commandAll(q);
    advance(20);
  }
  const double v = bridge.drive(0).velocity();
  ASSERT_GT(v, 1.0);
  // Commands stop. Within 100 ms the watchdog trips; then braking at 15 rad/s^2.
  int ms = 0;
  while (!bridge.drive(0).atRest() && ms < 1000) {
    advance(1);
    ++ms;
  }
  EXPECT_LE(ms, 100 + 1000.0 * v / 15.0 + 2);
  EXPECT_GE(ms, 100);
  EXPECT_EQ(bridge.state(0), DriveState::kDisabled);
  EXPECT_EQ(bridge.counters().watchdog_trips, 7u);
  // Re-enabled, it tracks again from where it stopped.
  const double stop = bridge.drive(0).position();
  control(DriveRequest::kEnable);
  commandAll(stop);
  advance(20);
  EXPECT_EQ(bridge.state(0), DriveState::kEnabled);
  EXPECT_NEAR(bridge.drive(0).position(), stop, 1e-3);
}

TEST_F(Fixture, DriveControlOutsideTheCounterWindowIsRejectedAndCounted) {
  enable();
  control_counter += 5;  // a jump of 6: frames injected or lost
  control(DriveRequest::kDisable);
  EXPECT_EQ(bridge.state(0), DriveState::kEnabled);
  EXPECT_EQ(bridge.counters().rejected_controls, 1u);
  EXPECT_EQ(bridge.counters().sequence_errors, 1u);
  ASSERT_FALSE(log.empty());
  EXPECT_NE(log.back().find("wrong alive-counter sequence"), std::string::npos) << log.back();
  // The checker follows the new sequence: the next frame in it is obeyed.
  control(DriveRequest::kDisable);
  EXPECT_EQ(bridge.state(0), DriveState::kDisabled);
  // After the watchdog (the master went silent), a restarted master's first frame counts.
  control(DriveRequest::kEnable);
  ASSERT_EQ(bridge.state(0), DriveState::kEnabled);
  advance(150);
  ASSERT_EQ(bridge.state(0), DriveState::kDisabled);
  control_counter = 0;
  control(DriveRequest::kEnable);
  EXPECT_EQ(bridge.state(0), DriveState::kEnabled);
  EXPECT_EQ(bridge.counters().rejected_controls, 1u);
}

TEST_F(Fixture, CorruptFramesAreRejectedAndCountedRepeatedFailuresFault) {
  enable();
  can_frame f;
  ASSERT_TRUE(bus::encode(bus::JointCommandMsg{2, 0.5, 0}, cmd_counter[2]++, &f));
  f.data[4] ^= 0x10;
  bridge.handleFrame(f, now);
  EXPECT_EQ(bridge.counters().crc_errors, 1u);
  EXPECT_EQ(bridge.counters().accepted_commands, 0u);
  EXPECT_EQ(bridge.state(2), DriveState::kEnabled);  // one failure does not fault
  command(2, 0.1);                                   // a good one clears the run
  EXPECT_EQ(bridge.counters().accepted_commands, 1u);
  for (int k = 0; k < 3; ++k) {
    ASSERT_TRUE(bus::encode(bus::JointCommandMsg{2, 0.1, 0}, cmd_counter[2]++, &f));
    f.data[0] ^= 0x01;
    bridge.handleFrame(f, now);
  }
  EXPECT_EQ(bridge.state(2), DriveState::kFault);
  EXPECT_EQ(bridge.state(1), DriveState::kEnabled);
  EXPECT_EQ(bridge.counters().faults, 1u);
  ASSERT_FALSE(log.empty());
  EXPECT_NE(log.back().find("3 rejected commands in a row, last: bad CRC"), std::string::npos)
      << log.back();
  // A duplicate is ignored without counting as a failure.
  command(1, 0.1);
  cmd_counter[1] = (cmd_counter[1] + 14) % 15;
  command(1, 0.1);
  EXPECT_EQ(bridge.counters().duplicates, 1u);
  // Fault reset, then enable again.
  control(DriveRequest::kFaultReset);
  EXPECT_EQ(bridge.state(2), DriveState::kDisabled);
  control(DriveRequest::kEnable);
  EXPECT_EQ(bridge.state(2), DriveState::kEnabled);
}

TEST_F(Fixture, OutOfLimitAndJumpingCommandsAreRejected) {
  enable();
  command(0, 1.99);      // within limits but a jump of 1.9 rad
  command(1, 0.1, 2.5);  // velocity beyond 2 rad/s
  can_frame f;
  ASSERT_TRUE(bus::encode(bus::JointCommandMsg{3, 5.0, 0}, cmd_counter[3]++, &f));
  bridge.handleFrame(f, now);  // beyond the upper limit of 2 rad
  EXPECT_EQ(bridge.counters().rejected_commands, 3u);
  EXPECT_EQ(bridge.counters().accepted_commands, 0u);
  advance(50);
  for (int j = 0; j < 4; ++j) EXPECT_NEAR(bridge.drive(j).position(), 0.1, 1e-6);
  command(0, 0.2);  // a step the joint can make is accepted
  EXPECT_EQ(bridge.counters().accepted_commands, 1u);
}

TEST_F(Fixture, EmergencyStopBrakesEveryDriveAtOnceAndLatches) {
  enable();
  double q = 0.1;
  for (int k = 0; k < 30; ++k) {
    q += 0.03;
    commandAll(q);
    advance(20);
  }
  ASSERT_GT(std::abs(bridge.drive(0).velocity()), 0.5);
  const size_t before = capture.sent.size();
  bus::EmergencyStopMsg e{3, 7};
  can_frame f;
  ASSERT_TRUE(bus::encode(e, 0, &f));
  f.data[5] ^= 1;  // even a corrupt emergency stop stops
  bridge.handleFrame(f, now);
  // States go out at once, every drive stopped.
  ASSERT_GE(capture.sent.size(), before + 7);
  for (int j = 0; j < 7; ++j) {
    EXPECT_EQ(lastState(j).state, DriveState::kEmergencyStop);
    EXPECT_EQ(lastState(j).velocity_rad_s, 0.0);
  }
  commandAll(q + 0.03);
  control(DriveRequest::kEnable);  // latched: enable alone does nothing
  advance(50);
  EXPECT_EQ(bridge.state(0), DriveState::kEmergencyStop);
  EXPECT_EQ(bridge.drive(0).velocity(), 0.0);
  // A fault reset does not release the latch; only the operator's ClearEmergencyStop does, and
  // only intact and with its key.
  control(DriveRequest::kFaultReset);
  control(DriveRequest::kEnable);
  advance(50);
  for (int j = 0; j < 7; ++j) EXPECT_EQ(bridge.state(j), DriveState::kEmergencyStop) << j;
  bus::ClearEmergencyStopMsg wrong_key;
  wrong_key.key = 0x1234;
  ASSERT_TRUE(bus::encode(wrong_key, 0, &f));
  bridge.handleFrame(f, now);
  ASSERT_TRUE(bus::encode(bus::ClearEmergencyStopMsg{}, 1, &f));
  f.data[3] ^= 1;  // corrupt
  bridge.handleFrame(f, now);
  EXPECT_EQ(bridge.counters().rejected_clears, 2u);
  EXPECT_EQ(bridge.state(0), DriveState::kEmergencyStop);
  bus::ClearEmergencyStopMsg clear;
  clear.reason = 9;
  ASSERT_TRUE(bus::encode(clear, 2, &f));
  bridge.handleFrame(f, now);
  EXPECT_EQ(bridge.counters().emergency_stop_clears, 1u);
  for (int j = 0; j < 7; ++j) {
    EXPECT_EQ(bridge.state(j), DriveState::kDisabled) << j;
    EXPECT_EQ(lastState(j).state, DriveState::kDisabled) << j;  // reported at once
  }
  advance(50);
  EXPECT_EQ(bridge.drive(0).velocity(), 0.0);
  control(DriveRequest::kEnable);
  EXPECT_EQ(bridge.state(0), DriveState::kEnabled);
}

// Delivers queued frames stamped 10 s in the future, as a transport's realtime-derived receive
// time reads after the system clock stepped.
class SkewedBus final : public bus::CanTransport {
 public:
  void push(const can_frame& f) {
    std::lock_guard<std::mutex> lock(mutex_);
    queue_.push_back(f);
  }
  bool send(const can_frame&) override { return true; }
  bus::ReceiveStatus receive(bus::ReceivedFrame* out, int64_t deadline_ns) override {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (!queue_.empty()) {
        out->frame = queue_.front();
        out->timestamp_ns = monotonicNs() + 10'000'000'000;
        queue_.pop_front();
        return bus::ReceiveStatus::kFrame;
      }
    }
    const int64_t wait = std::min<int64_t>(deadline_ns - monotonicNs(), 1'000'000);
    if (wait > 0) std::this_thread::sleep_for(std::chrono::nanoseconds(wait));
    return bus::ReceiveStatus::kTimeout;
  }
  bus::BusState state() const override { return bus::BusState::kErrorActive; }
  bus::TransportCounters counters() const override { return {}; }
  const std::string& name() const override { return name_; }

 private:
  std::mutex mutex_;
  std::deque<can_frame> queue_;
  std::string name_ = "skewed";
};

TEST(BridgeRun, WatchdogRunsOnTheBridgesOwnClockAtReception) {
  SkewedBus bus;
  Bridge bridge{bus, limits(), std::vector<double>(7, 0.1), BridgeOptions{}, {}};
  std::atomic<bool> stop{false};
  std::thread t([&] { bridge.run(stop); });
  bus::DriveControlMsg m;
  m.request.fill(DriveRequest::kEnable);
  can_frame f;
  ASSERT_TRUE(bus::encode(m, 0, &f));
  bus.push(f);
  for (int k = 0; k < 10; ++k) {  // 100 ms of commands, then silence
    for (int j = 0; j < 7; ++j) {
      ASSERT_TRUE(bus::encode(bus::JointCommandMsg{j, 0.1, 0}, uint8_t(k % 15), &f));
      bus.push(f);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(400));  // the watchdog is 100 ms
  stop = true;
  t.join();
  EXPECT_GT(bridge.counters().accepted_commands, 0u);
  EXPECT_EQ(bridge.counters().watchdog_trips, 7u)
      << "the frames' timestamps, 10 s ahead, kept the watchdog from tripping";
}

TEST(BridgeOptions, InvalidOptionsNameTheField) {
  BridgeOptions o;
  o.watchdog_ms = 0;
  EXPECT_NE(o.validate().find("watchdog_ms must be within [5"), std::string::npos);
  CaptureBus c;
  EXPECT_THROW(Bridge(c, limits(), std::vector<double>(6, 0), BridgeOptions{}),
               std::invalid_argument);
  try {
    Bridge(c, limits(), std::vector<double>(7, 3.0), BridgeOptions{});
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("start position of joint 1 must be within"),
              std::string::npos);
  }
}

}  // namespace
}  // namespace ngpmpc::bridge
