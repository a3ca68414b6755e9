// What can be checked of the SocketCAN transport without CAN in the kernel: the error-frame
// interpretation, and a clear refusal. The transport itself runs against vcan in the
// kernel-interface tests (tests/kernel).

#include "ngpmpc/bus/socketcan.h"

#include <gtest/gtest.h>
#include <linux/can/error.h>
#include <sys/socket.h>
#include <unistd.h>

namespace ngpmpc::bus {
namespace {

can_frame errorFrame(canid_t cls, uint8_t crtl = 0) {
  can_frame f{};
  f.can_id = CAN_ERR_FLAG | cls;
  f.len = CAN_ERR_DLC;
  f.data[1] = crtl;
  return f;
}

TEST(SocketCan, ErrorFramesMoveTheBusState) {
  EXPECT_EQ(nextBusState(BusState::kErrorActive, errorFrame(CAN_ERR_BUSOFF)), BusState::kBusOff);
  EXPECT_EQ(nextBusState(BusState::kBusOff, errorFrame(CAN_ERR_RESTARTED)), BusState::kErrorActive);
  EXPECT_EQ(nextBusState(BusState::kErrorActive, errorFrame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE)),
            BusState::kErrorPassive);
  EXPECT_EQ(nextBusState(BusState::kErrorPassive, errorFrame(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE)),
            BusState::kErrorActive);
  can_frame data{};
  data.can_id = 0x101;
  EXPECT_EQ(nextBusState(BusState::kBusOff, data), BusState::kBusOff);
}

TEST(SocketCan, OpeningNamesTheInterfaceAndTheReason) {
  const int probe = ::socket(PF_CAN, SOCK_RAW, CAN_RAW);
  const bool kernel_has_can = probe >= 0;
  if (probe >= 0) ::close(probe);
  try {
    openTransport("socketcan:ngpmpc-none0");
    FAIL() << "opened an interface that does not exist";
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("socketcan:ngpmpc-none0"), std::string::npos) << what;
    if (kernel_has_can)
      EXPECT_NE(what.find("no CAN interface 'ngpmpc-none0'"), std::string::npos) << what;
    else
      EXPECT_NE(what.find("this kernel has no SocketCAN"), std::string::npos) << what;
  }
  EXPECT_THROW(openTransport("socketcan:"), std::runtime_error);
  EXPECT_THROW(openTransport("socketcan:" + std::string(20, 'x')), std::runtime_error);
}

}  // namespace
}  // namespace ngpmpc::bus
