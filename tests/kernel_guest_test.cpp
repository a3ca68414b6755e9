// Kernel-interface tests, run inside a QEMU guest with Debian's kernel (tests/kernel): the
// SocketCAN transport over a real vcan0 and the V4L2 camera against the real vivid driver.
// Not a host test: tests/kernel/run_kernel_tests.sh puts this binary in the guest's image.

#include <gtest/gtest.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/ioctl.h>
#include <sys/socket.h>

#include <cstdlib>
#include <nlohmann/json.hpp>
#include <thread>

#include "child_process.h"
#include "ngpmpc/bus/e2e.h"
#include "ngpmpc/bus/joint_bus.h"
#include "ngpmpc/bus/socketcan.h"
#include "ngpmpc/common/clock.h"
#include "ngpmpc/model/robot_model.h"
#include "ngpmpc/robot/camera/v4l2_camera.h"
#include "ngpmpc/robot/joint_bus_master.h"
#include "number_text.h"

namespace ngpmpc {
namespace {

using bus::DriveState;

const char* kBus = "socketcan:vcan0";
// The bundled Panda's limits: the bridge's default model (its files are in the guest image).
model::JointLimits limits() { return model::RobotModel::panda().limits(); }
const Eigen::VectorXd kReady =
    (Eigen::VectorXd(7) << 0, -0.785, 0, -2.356, 0, 1.571, 0.785).finished();

// A raw CAN_RAW socket on vcan0 that knows nothing of the project's code: the independent
// sender and listener of these tests.
class RawSocket {
 public:
  explicit RawSocket(bool error_frames) {
    fd_ = ::socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (fd_ < 0) throw std::runtime_error("raw socket");
    ifreq ifr{};
    std::strcpy(ifr.ifr_name, "vcan0");
    ::ioctl(fd_, SIOCGIFINDEX, &ifr);
    if (error_frames) {
      const can_err_mask_t m = CAN_ERR_MASK;
      ::setsockopt(fd_, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &m, sizeof(m));
    }
    sockaddr_can a{};
    a.can_family = AF_CAN;
    a.can_ifindex = ifr.ifr_ifindex;
    ::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof(a));
  }
  ~RawSocket() { ::close(fd_); }
  bool send(const can_frame& f) { return ::write(fd_, &f, sizeof(f)) == ssize_t(sizeof(f)); }

 private:
  int fd_ = -1;
};

std::string bridgePath() {
  const char* p = std::getenv("NGPMPC_BRIDGE");
  return p ? p : "ngpmpc-bridge";
}

// The bridge on vcan0 as a separate process, and a master in this process.
struct BusFixture : ::testing::Test {
  std::unique_ptr<test::ChildProcess> bridge;
  std::unique_ptr<bus::CanTransport> transport;
  std::unique_ptr<robot::JointBusMaster> master;
  void SetUp() override {
    bridge = std::make_unique<test::ChildProcess>(
        std::vector<std::string>{bridgePath(), "--bus", kBus, "--q0", test::joinNumbers(kReady),
                                 "--status-json", "/tmp/bridge.json"},
        "/tmp/bridge.log");
    transport = bus::openTransport(kBus);
    master = std::make_unique<robot::JointBusMaster>(*transport, limits());
    master->start();
    const int64_t end = monotonicNs() + 20'000'000'000;
    while (master->health(monotonicNs()) == robot::BusHealth::kWaiting && monotonicNs() < end)
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    ASSERT_NE(master->health(monotonicNs()), robot::BusHealth::kWaiting) << bridge->log();
  }
  void TearDown() override {
    master.reset();
    if (bridge->running()) {
      bridge->signal(SIGTERM);
      bridge->wait(20);
    }
  }
  nlohmann::json stopBridge() {
    master->stop();
    bridge->signal(SIGTERM);
    EXPECT_EQ(bridge->wait(20), 0) << bridge->log();
    std::ifstream in("/tmp/bridge.json");
    return nlohmann::json::parse(in);
  }
  void enable() {
    master->sendRequest(bus::DriveRequest::kEnable);
    const int64_t end = monotonicNs() + 5'000'000'000;
    while (!master->allIn(DriveState::kEnabled) && monotonicNs() < end)
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    ASSERT_TRUE(master->allIn(DriveState::kEnabled));
  }
  // A scripted motion: joint j moves by amp_rad over 1 s and back, at 50 Hz.
  void scriptedMotion(double seconds, double amp_rad) {
    const int steps = int(seconds * 50);
    Eigen::VectorXd q(7), qd(7);
    for (int k = 0; k < steps; ++k) {
      const double t = k / 50.0, w = 2 * M_PI * 0.5;
      for (int j = 0; j < 7; ++j) {
        q[j] = kReady[j] + amp_rad * std::sin(w * t);
        qd[j] = amp_rad * w * std::cos(w * t);
      }
      ASSERT_TRUE(master->sendCommand(q, qd));
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  }
};

TEST_F(BusFixture, ScriptedMotionOverVcanIsFollowed) {
  enable();
  scriptedMotion(2.0, 0.2);  // ends back at the ready pose, after one full period and more
  robot::JointBusStates s;
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  master->latest(&s);
  double moved_back = 0;
  for (int j = 0; j < 7; ++j) moved_back = std::max(moved_back, std::abs(s.q[j] - kReady[j]));
  EXPECT_LT(moved_back, 0.03);
  const nlohmann::json b = stopBridge();
  EXPECT_GE(b["accepted_commands"].get<int>(), 7 * 90);
  EXPECT_EQ(b["crc_errors"], 0);
}

TEST_F(BusFixture, FrameWithABadE2eGuardFromARawSenderIsRejected) {
  enable();
  can_frame f;
  ASSERT_TRUE(bus::encode(bus::JointCommandMsg{0, kReady[0] + 0.1, 0}, 0, &f));
  f.data[0] ^= 0x5A;  // the guard no longer matches
  RawSocket raw(false);
  ASSERT_TRUE(raw.send(f));
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  robot::JointBusStates s;
  master->latest(&s);
  EXPECT_NEAR(s.q[0], kReady[0], 1e-4);  // it did not move
  const nlohmann::json b = stopBridge();
  EXPECT_EQ(b["crc_errors"], 1);
  EXPECT_EQ(b["accepted_commands"], 0);
}

TEST(SocketCan, ErrorFramesAreReceivedWhenOptedIn) {
  auto transport = bus::openTransport(kBus);  // opts in to every error class
  RawSocket raw(false);
  can_frame e{};
  e.can_id = CAN_ERR_FLAG | CAN_ERR_BUSOFF;
  e.len = CAN_ERR_DLC;
  ASSERT_TRUE(raw.send(e));
  bus::ReceivedFrame rx;
  ASSERT_EQ(transport->receive(&rx, monotonicNs() + 2'000'000'000),
            bus::ReceiveStatus::kErrorFrame);
  EXPECT_EQ(transport->state(), bus::BusState::kBusOff);
  EXPECT_GT(rx.timestamp_ns, 0);
  EXPECT_LE(std::abs(monotonicNs() - rx.timestamp_ns), 1'000'000'000);
  e.can_id = CAN_ERR_FLAG | CAN_ERR_RESTARTED;
  ASSERT_TRUE(raw.send(e));
  ASSERT_EQ(transport->receive(&rx, monotonicNs() + 2'000'000'000),
            bus::ReceiveStatus::kErrorFrame);
  EXPECT_EQ(transport->state(), bus::BusState::kErrorActive);
  // A data frame comes through as a frame, with the same identifier and bytes.
  can_frame d{};
  d.can_id = 0x123;
  d.len = 8;
  for (int i = 0; i < 8; ++i) d.data[i] = uint8_t(i * 17);
  ASSERT_TRUE(raw.send(d));
  ASSERT_EQ(transport->receive(&rx, monotonicNs() + 2'000'000'000), bus::ReceiveStatus::kFrame);
  EXPECT_EQ(rx.frame.can_id, 0x123u);
  EXPECT_EQ(std::memcmp(rx.frame.data, d.data, 8), 0);
}

TEST_F(BusFixture, ClientKilledDrivesRestWithinWatchdogPlusBraking) {
  // The client is a child process commanding motion; it is killed mid-motion.
  master->stop();
  master.reset();
  const pid_t child = fork();
  if (child == 0) {
    auto t = bus::openTransport(kBus);
    robot::JointBusMaster m(*t, limits());
    m.start();
    m.sendRequest(bus::DriveRequest::kEnable);
    Eigen::VectorXd q = kReady, qd = Eigen::VectorXd::Zero(7);
    for (int k = 0; k < 100000; ++k) {
      q[0] = kReady[0] + std::min(1.5, 0.01 * k);  // ramps at 0.5 rad/s, then holds
      qd[0] = k < 150 ? 0.5 : 0.0;
      m.sendCommand(q, qd);
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    _exit(0);
  }
  auto t = bus::openTransport(kBus);
  robot::JointBusMaster listen(*t, limits());
  listen.start();
  robot::JointBusStates s;
  const int64_t end = monotonicNs() + 20'000'000'000;
  do {
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
    listen.latest(&s);
  } while (std::abs(s.qd[0]) < 0.3 && monotonicNs() < end);
  ASSERT_GE(std::abs(s.qd[0]), 0.3);
  const double v = std::abs(s.qd[0]);
  const int64_t t_kill = monotonicNs();
  ::kill(child, SIGKILL);
  waitpid(child, nullptr, 0);
  int64_t t_rest = 0;
  while (monotonicNs() < t_kill + 3'000'000'000) {
    listen.latest(&s);
    bool rest = true;
    for (int j = 0; j < 7; ++j) rest = rest && s.holding[j] && std::abs(s.qd[j]) < 1e-3;
    if (rest && s.received_ns[0] > t_kill) {
      t_rest = s.received_ns[0];
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  ASSERT_GT(t_rest, 0);
  const double ms = (t_rest - t_kill) * 1e-6, bound = 100 + 1000 * v / 15.0;
  std::printf("guest: at rest %.1f ms after the kill (bound %.1f ms + a 5 ms state period)\n", ms,
              bound);
  EXPECT_LE(ms, bound + 5 + 25);  // + one state period, and scheduling under emulation
  listen.stop();
  master = std::make_unique<robot::JointBusMaster>(*transport, limits());
  const nlohmann::json b = stopBridge();
  EXPECT_EQ(b["watchdog_trips"], 7);
}

TEST_F(BusFixture, EmergencyStopStopsEveryDriveWithinOneStatePeriod) {
  enable();
  Eigen::VectorXd q = kReady, qd = Eigen::VectorXd::Zero(7);
  robot::JointBusStates s;
  for (int k = 0; k < 100; ++k) {
    q[0] = kReady[0] + 0.012 * k;
    qd[0] = 0.6;
    master->sendCommand(q, qd);
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    master->latest(&s);
    if (std::abs(s.qd[0]) > 0.3) break;
  }
  ASSERT_GT(std::abs(s.qd[0]), 0.3);
  RawSocket raw(false);
  can_frame f;
  ASSERT_TRUE(bus::encode(bus::EmergencyStopMsg{3, 9}, 0, &f));
  const int64_t t_stop = monotonicNs();
  ASSERT_TRUE(raw.send(f));
  int64_t t_stopped = 0;
  while (monotonicNs() < t_stop + 1'000'000'000) {
    master->latest(&s);
    bool stopped = true;
    for (int j = 0; j < 7; ++j)
      stopped = stopped && s.state[j] == DriveState::kEmergencyStop && s.qd[j] == 0 &&
                s.received_ns[j] > t_stop;
    if (stopped) {
      t_stopped = *std::max_element(s.received_ns.begin(), s.received_ns.end());
      break;
    }
    std::this_thread::sleep_for(std::chrono::microseconds(200));
  }
  ASSERT_GT(t_stopped, 0);
  const double ms = (t_stopped - t_stop) * 1e-6;
  std::printf("guest: every drive stopped %.2f ms after the emergency stop\n", ms);
  EXPECT_LE(ms, 5.0 + 20.0);  // one state period, and scheduling under software emulation
  const nlohmann::json b = stopBridge();
  EXPECT_EQ(b["emergency_stops"], 1);
}

// vivid's default test pattern: 75 % colour bars (white, yellow, cyan, green, magenta, red,
// blue, black), in RGB.
const cv::Vec3b kBars[8] = {{191, 191, 191}, {191, 191, 0}, {0, 191, 191}, {0, 191, 0},
                            {191, 0, 191},   {191, 0, 0},   {0, 0, 191},   {0, 0, 0}};

void checkBars(const cv::Mat& rgb, int tolerance) {
  for (int bar = 0; bar < 8; ++bar) {
    const int x = rgb.cols * (2 * bar + 1) / 16;
    const cv::Vec3b p = rgb.at<cv::Vec3b>(rgb.rows * 3 / 4, x);
    for (int c = 0; c < 3; ++c)
      EXPECT_NEAR(p[c], kBars[bar][c], tolerance) << "bar " << bar << " channel " << c;
  }
}

void stream(robot::PixelFormat format) {
  robot::V4l2Options o;
  o.formats = {format};
  robot::V4l2Camera cam(o);
  EXPECT_EQ(cam.format(), format);
  EXPECT_EQ(cam.width(), 640);
  EXPECT_EQ(cam.height(), 480);
  robot::CameraFrame f;
  int64_t last_t = 0;
  uint64_t last_seq = 0;
  for (int i = 0; i < 30; ++i) {
    ASSERT_TRUE(cam.grab(&f, 5000)) << "frame " << i;
    ASSERT_EQ(f.rgb.cols, 640);
    ASSERT_EQ(f.rgb.rows, 480);
    ASSERT_EQ(f.rgb.type(), CV_8UC3);
    EXPECT_LE(std::abs(f.timestamp_ns - monotonicNs()), 2'000'000'000) << "frame " << i;
    if (i > 0) {
      EXPECT_GT(f.timestamp_ns, last_t);
      EXPECT_GT(f.sequence, last_seq);
    }
    last_t = f.timestamp_ns;
    last_seq = f.sequence;
  }
  checkBars(f.rgb, 12);
}

TEST(V4l2, VividStreamsYuyvByMmap) {
  const auto formats = robot::V4l2Camera::offeredFormats("/dev/video0");
  std::string list;
  for (const auto& s : formats) list += s + " ";
  std::printf("guest: /dev/video0 offers %s\n", list.c_str());
  stream(robot::PixelFormat::kYuyv);
}

TEST(V4l2, VividStreamsASecondNegotiatedFormat) {
  // vivid offers no MJPEG; where it is offered it is tested, otherwise RGB24 is negotiated.
  const auto formats = robot::V4l2Camera::offeredFormats("/dev/video0");
  const bool mjpeg = std::find(formats.begin(), formats.end(), "MJPG") != formats.end();
  std::printf("guest: MJPEG %s\n", mjpeg ? "offered: streaming it" : "not offered: RGB24 instead");
  stream(mjpeg ? robot::PixelFormat::kMjpeg : robot::PixelFormat::kRgb24);
}

TEST(V4l2, MissingDeviceAndDeviceOpenedTwiceGiveClearErrors) {
  robot::V4l2Options o;
  o.device = "/dev/video99";
  try {
    robot::V4l2Camera cam(o);
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("no such device"), std::string::npos) << e.what();
  }
  robot::V4l2Camera first(robot::V4l2Options{});
  try {
    robot::V4l2Camera second(robot::V4l2Options{});
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("busy: another process is streaming"), std::string::npos)
        << e.what();
  }
}

}  // namespace
}  // namespace ngpmpc
