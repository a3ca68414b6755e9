#include "ngpmpc/bus/socketcan.h"
#include "ngpmpc/common/clock.h"

#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <linux/net_tstamp.h>
#include <net/if.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <ctime>
#include <stdexcept>

namespace ngpmpc::bus {
namespace {

class SocketCanTransport final : public CanTransport {
 public:
  explicit SocketCanTransport(const std::string& ifname) : name_("socketcan:" + ifname) {
    if (ifname.empty() || ifname.size() >= IFNAMSIZ)
      throw std::runtime_error("interface name must be 1 to " + std::to_string(IFNAMSIZ - 1) +
                               " characters, got '" + ifname + "'");
    fd_ = ::socket(PF_CAN, SOCK_RAW | SOCK_CLOEXEC, CAN_RAW);
    if (fd_ < 0) {
      const int e = errno;
      throw std::runtime_error(
          std::string("socket(AF_CAN, SOCK_RAW, CAN_RAW) failed: ") + strerror(e) +
          (e == EAFNOSUPPORT ? " (this kernel has no SocketCAN; use a mock:NAME bus)" : ""));
    }
    ifreq ifr{};
    std::strncpy(ifr.ifr_name, ifname.c_str(), IFNAMSIZ - 1);
    if (::ioctl(fd_, SIOCGIFINDEX, &ifr) < 0) fail("no CAN interface '" + ifname + "'");
    const can_err_mask_t err_mask = CAN_ERR_MASK;
    if (::setsockopt(fd_, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &err_mask, sizeof(err_mask)) < 0)
      fail("setsockopt(CAN_RAW_ERR_FILTER)");
    const int flags = SOF_TIMESTAMPING_RX_SOFTWARE | SOF_TIMESTAMPING_SOFTWARE;
    if (::setsockopt(fd_, SOL_SOCKET, SO_TIMESTAMPING, &flags, sizeof(flags)) < 0)
      fail("setsockopt(SO_TIMESTAMPING)");
    sockaddr_can addr{};
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (::bind(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) < 0)
      fail("bind to '" + ifname + "'");
  }
  ~SocketCanTransport() override {
    if (fd_ >= 0) ::close(fd_);
  }

  bool send(const can_frame& frame) override {
    const ssize_t n = ::send(fd_, &frame, sizeof(frame), MSG_DONTWAIT);
    if (n != ssize_t(sizeof(frame))) {
      ++counters_.send_failed;
      return false;
    }
    ++counters_.sent;
    return true;
  }

  ReceiveStatus receive(ReceivedFrame* out, int64_t deadline_ns) override {
    for (;;) {
      const int64_t now = monotonicNs();
      const int64_t wait_ms = deadline_ns > now ? (deadline_ns - now + 999'999) / 1'000'000 : 0;
      pollfd p{fd_, POLLIN, 0};
      const int r = ::poll(&p, 1, int(wait_ms));
      if (r < 0 && errno == EINTR) continue;
      if (r < 0) return ReceiveStatus::kFailed;
      if (r == 0) {
        if (monotonicNs() >= deadline_ns) return ReceiveStatus::kTimeout;
        continue;
      }
      iovec iov{&out->frame, sizeof(out->frame)};
      alignas(cmsghdr) char control[CMSG_SPACE(3 * sizeof(timespec))];
      msghdr msg{};
      msg.msg_iov = &iov;
      msg.msg_iovlen = 1;
      msg.msg_control = control;
      msg.msg_controllen = sizeof(control);
      const ssize_t n = ::recvmsg(fd_, &msg, MSG_DONTWAIT);
      if (n < 0 && (errno == EAGAIN || errno == EINTR)) continue;
      if (n != ssize_t(sizeof(can_frame))) return ReceiveStatus::kFailed;
      // Kernel receive time (CLOCK_REALTIME) moved onto CLOCK_MONOTONIC.
      out->timestamp_ns = monotonicNs();  // when the kernel gives none
      for (cmsghdr* c = CMSG_FIRSTHDR(&msg); c; c = CMSG_NXTHDR(&msg, c))
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SO_TIMESTAMPING) {
          timespec ts[3];
          std::memcpy(ts, CMSG_DATA(c), sizeof(ts));
          const int64_t rx_real = int64_t(ts[0].tv_sec) * 1'000'000'000 + ts[0].tv_nsec;
          out->timestamp_ns = realtimeToMonotonicNs(rx_real);
        }
      if (out->frame.can_id & CAN_ERR_FLAG) {
        state_ = nextBusState(state_, out->frame);
        ++counters_.error_frames;
        return ReceiveStatus::kErrorFrame;
      }
      ++counters_.received;
      return ReceiveStatus::kFrame;
    }
  }

  BusState state() const override { return state_; }
  TransportCounters counters() const override { return counters_; }
  const std::string& name() const override { return name_; }

 private:
  [[noreturn]] void fail(const std::string& what) {
    const int e = errno;
    ::close(fd_);
    fd_ = -1;
    throw std::runtime_error(what + ": " + strerror(e));
  }

  std::string name_;
  int fd_ = -1;
  BusState state_ = BusState::kErrorActive;
  TransportCounters counters_;
};

}  // namespace

std::unique_ptr<CanTransport> openSocketCan(const std::string& interface_name) {
  return std::make_unique<SocketCanTransport>(interface_name);
}

}  // namespace ngpmpc::bus
