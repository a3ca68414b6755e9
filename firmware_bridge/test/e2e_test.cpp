#include "ngpmpc/bus/e2e.h"

#include <gtest/gtest.h>

#include <cstring>

namespace ngpmpc::bus {
namespace {

TEST(E2e, Crc8J1850CheckValue) {
  const char* s = "123456789";
  EXPECT_EQ(crc8J1850(reinterpret_cast<const uint8_t*>(s), 9), 0x4B);
  EXPECT_EQ(crc8J1850(nullptr, 0), 0x00);  // 0xFF in, nothing, 0xFF out
}

TEST(E2e, EverySingleBitFlipIsDetected) {
  uint8_t data[8] = {0, 0x30, 0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC};
  e2eProtect(0x123, 7, data);
  E2eChecker ok;
  EXPECT_EQ(ok.check(0x123, data), E2eStatus::kOk);
  for (int bit = 0; bit < 64; ++bit) {
    uint8_t bad[8];
    std::memcpy(bad, data, 8);
    bad[bit / 8] ^= uint8_t(1 << (bit % 8));
    E2eChecker c;
    EXPECT_EQ(c.check(0x123, bad), E2eStatus::kBadCrc) << "bit " << bit;
  }
  // The data ID is covered: the same payload under another identifier fails.
  E2eChecker other;
  EXPECT_EQ(other.check(0x124, data), E2eStatus::kBadCrc);
}

TEST(E2e, CounterSequence) {
  E2eChecker c(/*max_delta=*/3);
  uint8_t d[8] = {};
  auto send = [&](uint8_t counter) {
    e2eProtect(0x101, counter, d);
    return c.check(0x101, d);
  };
  EXPECT_EQ(send(0), E2eStatus::kOk);
  EXPECT_EQ(send(1), E2eStatus::kOk);
  EXPECT_EQ(send(1), E2eStatus::kRepeated);
  EXPECT_EQ(send(3), E2eStatus::kOkSomeLost);
  EXPECT_EQ(send(9), E2eStatus::kWrongSequence);
  EXPECT_EQ(send(10), E2eStatus::kOk);  // resynchronised
  for (uint8_t k = 11; k < 15; ++k) EXPECT_EQ(send(k), E2eStatus::kOk);
  EXPECT_EQ(send(0), E2eStatus::kOk);  // 14 -> 0 wraps
  // Counter value 15 is never sent: a frame carrying it is invalid even with a right CRC.
  d[1] = (d[1] & 0xF0) | 15;
  d[0] = e2eCrc(0x101, d);
  EXPECT_EQ(c.check(0x101, d), E2eStatus::kBadCrc);
}

}  // namespace
}  // namespace ngpmpc::bus
