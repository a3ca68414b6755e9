#include "ngpmpc/bus/mock_bus.h"

#include <gtest/gtest.h>
#include <linux/can/error.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <thread>

#include "ngpmpc/bus/e2e.h"
#include "ngpmpc/common/clock.h"

namespace ngpmpc::bus {
namespace {

std::string uniqueBus(const char* tag) {
  return std::string("test-") + tag + "-" + std::to_string(::getpid());
}

struct BusGuard {
  std::string name;
  explicit BusGuard(const char* tag) : name(uniqueBus(tag)) { MockBusControl::unlink(name); }
  ~BusGuard() { MockBusControl::unlink(name); }
};

can_frame frame(uint32_t id, uint32_t value) {
  can_frame f{};
  f.can_id = id;
  f.len = 8;
  std::memcpy(f.data + 2, &value, 4);
  e2eProtect(id, uint8_t(value % kCounterModulo), f.data);
  return f;
}
uint32_t valueOf(const can_frame& f) {
  uint32_t v;
  std::memcpy(&v, f.data + 2, 4);
  return v;
}
int64_t in(double ms) { return monotonicNs() + int64_t(ms * 1e6); }

TEST(MockBus, EveryFrameToEveryOtherEndpointNotTheSender) {
  BusGuard g("fanout");
  auto a = openMockBus(g.name), b = openMockBus(g.name), c = openMockBus(g.name);
  const can_frame sent = frame(0x101, 1);
  ASSERT_TRUE(a->send(sent));
  ReceivedFrame r;
  for (CanTransport* t : {b.get(), c.get()}) {
    ASSERT_EQ(t->receive(&r, in(100)), ReceiveStatus::kFrame);
    EXPECT_EQ(r.frame.can_id, 0x101u);
    EXPECT_EQ(valueOf(r.frame), 1u);
    EXPECT_EQ(std::memcmp(&r.frame, &sent, sizeof(can_frame)), 0);  // exact
  }
  EXPECT_EQ(a->receive(&r, in(5)), ReceiveStatus::kTimeout);  // not its own frame
  // A late joiner sees only what is sent after it joined.
  auto d = openMockBus(g.name);
  EXPECT_EQ(d->receive(&r, in(5)), ReceiveStatus::kTimeout);
  ASSERT_TRUE(b->send(frame(0x181, 2)));
  ASSERT_EQ(d->receive(&r, in(100)), ReceiveStatus::kFrame);
  EXPECT_EQ(valueOf(r.frame), 2u);
  ASSERT_EQ(a->receive(&r, in(100)), ReceiveStatus::kFrame);
  EXPECT_EQ(valueOf(r.frame), 2u);
}

TEST(MockBus, PerSenderOrderAcrossProcesses) {
  BusGuard g("order");
  auto rx = openMockBus(g.name);
  constexpr uint32_t kFrames = 3000;
  std::vector<pid_t> children;
  for (uint32_t sender = 0; sender < 2; ++sender) {
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      auto tx = openMockBus(g.name);
      for (uint32_t i = 0; i < kFrames; ++i) {
        tx->send(frame(0x200 + sender, i));
        if (i % 64 == 0) std::this_thread::sleep_for(std::chrono::microseconds(200));
      }
      _exit(0);
    }
    children.push_back(pid);
  }
  uint32_t next[2] = {0, 0};
  ReceivedFrame r;
  while (next[0] < kFrames || next[1] < kFrames) {
    ASSERT_EQ(rx->receive(&r, in(2000)), ReceiveStatus::kFrame)
        << "got " << next[0] << " and " << next[1];
    const uint32_t s = r.frame.can_id - 0x200;
    ASSERT_LT(s, 2u);
    ASSERT_EQ(valueOf(r.frame), next[s]) << "sender " << s;
    ++next[s];
  }
  for (pid_t p : children) {
    int status = 0;
    waitpid(p, &status, 0);
    EXPECT_EQ(status, 0);
  }
  EXPECT_EQ(rx->counters().overruns, 0u);
}

TEST(MockBus, InjectedDropCorruptionAndDuplication) {
  BusGuard g("faults");
  auto tx = openMockBus(g.name), rx = openMockBus(g.name);
  MockBusControl control(g.name);
  MockBusFaults f;
  f.drop_rate = 0.1;
  f.corrupt_rate = 0.1;
  f.duplicate_rate = 0.1;
  control.setFaults(f);
  constexpr int kFrames = 2000;
  int received = 0, corrupt = 0, duplicates = 0;
  uint32_t last = UINT32_MAX;
  ReceivedFrame r;
  for (int i = 0; i < kFrames; ++i) {
    tx->send(frame(0x101, uint32_t(i)));
    while (rx->receive(&r, in(0)) == ReceiveStatus::kFrame) {
      ++received;
      E2eChecker c;
      if (c.check(0x101, r.frame.data) == E2eStatus::kBadCrc)
        ++corrupt;
      else if (valueOf(r.frame) == last)
        ++duplicates;
      else
        last = valueOf(r.frame);
    }
  }
  const MockBusStats s = control.stats();
  // Every injected fault is counted by the bus and seen by the receiver.
  EXPECT_NEAR(double(s.dropped) / kFrames, 0.1, 0.03);
  EXPECT_NEAR(double(s.corrupted) / kFrames, 0.09, 0.03);  // of the frames not dropped
  EXPECT_GE(uint64_t(corrupt), s.corrupted);  // a corrupted frame may also be duplicated
  EXPECT_LE(uint64_t(corrupt), s.corrupted + s.duplicated);
  EXPECT_GT(duplicates, 0);
  EXPECT_EQ(uint64_t(received), kFrames - s.dropped + s.duplicated);
  // Invalid settings are refused, naming the field and the limit.
  MockBusFaults bad;
  bad.drop_rate = 1.5;
  try {
    control.setFaults(bad);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("drop_rate must be within [0, 1]"), std::string::npos);
  }
}

TEST(MockBus, DelayKeepsOrderAndDelaysDelivery) {
  BusGuard g("delay");
  auto tx = openMockBus(g.name), rx = openMockBus(g.name);
  MockBusControl control(g.name);
  MockBusFaults f;
  f.delay_ms = 20;
  control.setFaults(f);
  const int64_t t0 = monotonicNs();
  for (uint32_t i = 0; i < 5; ++i) tx->send(frame(0x101, i));
  ReceivedFrame r;
  EXPECT_EQ(rx->receive(&r, in(5)), ReceiveStatus::kTimeout);
  for (uint32_t i = 0; i < 5; ++i) {
    ASSERT_EQ(rx->receive(&r, in(200)), ReceiveStatus::kFrame);
    EXPECT_EQ(valueOf(r.frame), i);
  }
  EXPECT_GE(monotonicNs() - t0, 20'000'000);
}

TEST(MockBus, BusOffRefusesSendsAndReportsErrorFrames) {
  BusGuard g("busoff");
  auto tx = openMockBus(g.name), rx = openMockBus(g.name);
  MockBusControl control(g.name);
  control.busOff(30);
  EXPECT_EQ(tx->state(), BusState::kBusOff);
  EXPECT_FALSE(tx->send(frame(0x101, 1)));
  EXPECT_EQ(tx->counters().send_failed, 1u);
  ReceivedFrame r;
  ASSERT_EQ(rx->receive(&r, in(10)), ReceiveStatus::kErrorFrame);
  EXPECT_TRUE(r.frame.can_id & CAN_ERR_BUSOFF);
  ASSERT_EQ(rx->receive(&r, in(200)), ReceiveStatus::kErrorFrame);  // the restart
  EXPECT_TRUE(r.frame.can_id & CAN_ERR_RESTARTED);
  EXPECT_EQ(tx->state(), BusState::kErrorActive);
  EXPECT_TRUE(tx->send(frame(0x101, 2)));
  ASSERT_EQ(rx->receive(&r, in(100)), ReceiveStatus::kFrame);
  EXPECT_EQ(valueOf(r.frame), 2u);
}

TEST(MockBus, PartitionLosesEveryFrameForItsDuration) {
  BusGuard g("partition");
  auto tx = openMockBus(g.name), rx = openMockBus(g.name);
  MockBusControl control(g.name);
  control.partition(30);
  EXPECT_TRUE(tx->send(frame(0x101, 1)));  // on the wire, heard by nobody
  ReceivedFrame r;
  EXPECT_EQ(rx->receive(&r, in(5)), ReceiveStatus::kTimeout);
  std::this_thread::sleep_for(std::chrono::milliseconds(35));
  EXPECT_TRUE(tx->send(frame(0x101, 2)));
  ASSERT_EQ(rx->receive(&r, in(100)), ReceiveStatus::kFrame);
  EXPECT_EQ(valueOf(r.frame), 2u);
  EXPECT_EQ(control.stats().partitioned, 1u);
  EXPECT_THROW(control.partition(NAN), std::invalid_argument);
  EXPECT_THROW(control.busOff(-1), std::invalid_argument);
}

TEST(MockBus, BadNamesAndSpecsAreRefused) {
  EXPECT_THROW(openMockBus("../etc"), std::invalid_argument);
  EXPECT_THROW(openMockBus(""), std::invalid_argument);
  EXPECT_THROW(openMockBus(std::string(65, 'a')), std::invalid_argument);
  try {
    openTransport("udp:foo");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("expected socketcan:IFNAME"), std::string::npos);
  }
  try {
    openTransport("mock:a/b");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("[A-Za-z0-9_-]"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace ngpmpc::bus
