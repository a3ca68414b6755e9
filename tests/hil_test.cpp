// Hardware-in-loop on the mock bus: ngpmpc-robot and ngpmpc-bridge run as separate processes,
// joined by a mock CAN bus; this test process is a third endpoint that listens to every frame
// (and, for some cases, plays a rogue master or sends an emergency stop). Faults are injected
// into the bus itself.

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <mutex>
#include <nlohmann/json.hpp>
#include <random>
#include <thread>

#include "child_process.h"
#include "ngpmpc/bus/e2e.h"
#include "ngpmpc/bus/joint_bus.h"
#include "ngpmpc/bus/mock_bus.h"
#include "ngpmpc/common/clock.h"
#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/robot/esdf_map.h"
#include "ngpmpc/sim/control_eval.h"
#include "ngpmpc/sim/scene.h"
#include "number_text.h"

namespace ngpmpc {
namespace {

namespace fs = std::filesystem;

// The sanitizer build cannot hold the 50 Hz control period on this machine (every MPPI step
// overruns), so there the checks that depend on the controller keeping time (accuracy against
// the in-process run, no watchdog trip, no fault) are left to the Release suite; every scenario
// still runs, with every process under the sanitizers.
constexpr bool kTimingChecks = NGPMPC_HIL_TIMING_CHECKS;
using bus::DriveState;
using test::ChildProcess;

const fs::path kOut = fs::temp_directory_path() / ("ngpmpc_hil_test_" + std::to_string(getpid()));

struct Observed {
  int64_t t_ns;
  can_frame frame;
};

// Records every frame on the bus with its reception time.
class Listener {
 public:
  explicit Listener(const std::string& bus) : endpoint_(bus::openMockBus(bus)) {
    thread_ = std::thread([this] {
      bus::ReceivedFrame rx;
      while (running_) {
        if (endpoint_->receive(&rx, monotonicNs() + 5'000'000) == bus::ReceiveStatus::kFrame) {
          std::lock_guard<std::mutex> lock(mutex_);
          frames_.push_back({monotonicNs(), rx.frame});
        }
      }
    });
  }
  ~Listener() {
    running_ = false;
    thread_.join();
  }
  std::vector<Observed> frames() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return frames_;
  }
  // Joint states in arrival order.
  std::vector<std::pair<int64_t, bus::JointStateMsg>> states(int64_t since_ns = 0) const {
    std::vector<std::pair<int64_t, bus::JointStateMsg>> out;
    for (const Observed& o : frames()) {
      bus::JointStateMsg m;
      bus::E2eChecker check;
      if (o.t_ns >= since_ns && bus::decode(o.frame, &m) &&
          check.check(o.frame.can_id, o.frame.data) != bus::E2eStatus::kBadCrc)
        out.emplace_back(o.t_ns, m);
    }
    return out;
  }
  // Waits until `pred(latest state of every joint)` holds; returns the time, or -1.
  int64_t waitFor(const std::function<bool(const std::array<bus::JointStateMsg, 7>&)>& pred,
                  double timeout_s, int64_t since_ns = 0) const {
    const int64_t end = monotonicNs() + int64_t(timeout_s * 1e9);
    while (monotonicNs() < end) {
      std::array<bus::JointStateMsg, 7> latest{};
      std::array<bool, 7> seen{};
      for (const auto& [t, m] : states(since_ns)) {
        latest[m.joint] = m;
        seen[m.joint] = true;
        bool all = true;
        for (bool s : seen) all = all && s;
        if (all && pred(latest)) return t;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    return -1;
  }
  bus::CanTransport& endpoint() { return *endpoint_; }

 private:
  std::unique_ptr<bus::CanTransport> endpoint_;
  mutable std::mutex mutex_;
  std::vector<Observed> frames_;
  std::atomic<bool> running_{true};
  std::thread thread_;
};

bool moving(const std::array<bus::JointStateMsg, 7>& s) {
  // Under the sanitizers the controller's overrunning steps move the arm slowly.
  const double threshold = kTimingChecks ? 0.15 : 0.03;
  for (const auto& m : s)
    if (std::abs(m.velocity_rad_s) > threshold) return true;
  return false;
}
bool allAtRestHolding(const std::array<bus::JointStateMsg, 7>& s) {
  for (const auto& m : s)
    if (!m.holding || std::abs(m.velocity_rad_s) > 1e-3) return false;
  return true;
}

nlohmann::json readJson(const fs::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}

class Hil : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    fs::create_directories(kOut);
    scene_ =
        new sim::Scene(sim::loadScene(fs::path(NGPMPC_SOURCE_DIR) / "sim/scenes/tabletop-1.json"));
    truth_ = new sim::GroundTruth(*scene_);
    model_ = new model::RobotModel(model::RobotModel::panda());
    esdf_ = kOut / "tabletop-1.vdb";
    const std::string cmd = std::string(NGPMPC_CLI) + " --quiet gt-esdf " + NGPMPC_SOURCE_DIR +
                            "/sim/scenes/tabletop-1.json --out " + esdf_.string() +
                            " --voxel 0.02 > /dev/null";
    ASSERT_EQ(std::system(cmd.c_str()), 0);
    map_ = new robot::EsdfMap(readEsdfVdb(esdf_));
    // One admissible start and goal of the Table II protocol, and the in-process reference run.
    sim::ControlEvalOptions o;
    o.mppi.particles = NGPMPC_HIL_PARTICLES;
    std::mt19937_64 rng(11);
    for (int attempt = 0; attempt < 10; ++attempt) {
      auto a = sim::drawAdmissiblePose(*truth_, *model_, o, rng);
      auto b = sim::drawAdmissiblePose(*truth_, *model_, o, rng);
      ASSERT_TRUE(a && b);
      if ((a->T_base_tcp.translation() - b->T_base_tcp.translation()).norm() < 0.25) continue;
      start_ = new sim::AdmissiblePose(*a);
      goal_ = new sim::AdmissiblePose(*b);
      break;
    }
    ASSERT_NE(start_, nullptr);
    reference_ = new sim::RunResult(sim::runReach(*truth_, *model_, *map_, *start_, *goal_, o));
    ASSERT_TRUE(reference_->success)
        << "in-process reference run failed: error " << reference_->goal_error_m;
  }
  static void TearDownTestSuite() { fs::remove_all(kOut); }

  void SetUp() override {
    bus_ = std::string("hil-") + ::testing::UnitTest::GetInstance()->current_test_info()->name() +
           "-" + std::to_string(getpid());
    bus::MockBusControl::unlink(bus_);
    control_ = std::make_unique<bus::MockBusControl>(bus_);
    listener_ = std::make_unique<Listener>(bus_);
  }
  void TearDown() override {
    robot_.reset();
    bridge_.reset();
    listener_.reset();
    control_.reset();
    bus::MockBusControl::unlink(bus_);
  }

  void startBridge() {
    bridge_ = std::make_unique<ChildProcess>(
        std::vector<std::string>{NGPMPC_BRIDGE, "--bus", "mock:" + bus_, "--q0",
                                 test::joinNumbers(start_->q), "--status-json",
                                 (kOut / (bus_ + "-bridge.json")).string()},
        (kOut / (bus_ + "-bridge.log")).string());
    ASSERT_GE(listener_->waitFor([](const auto&) { return true; }, 5.0), 0) << bridge_->log();
  }
  void startRobot(std::vector<std::string> extra = {}) {
    const Eigen::Vector3d g = goal_->T_base_tcp.translation();
    const Eigen::Matrix3d R = goal_->T_base_tcp.linear();
    char goal[128];
    std::snprintf(goal, sizeof(goal), "%.9f,%.9f,%.9f,%.9f", g.x(), g.y(), g.z(),
                  std::atan2(R(1, 0), R(0, 0)));
    char safe_z[32];
    std::snprintf(safe_z, sizeof(safe_z), "%.9f", scene_->workspace_max.z() + 0.12);
    std::vector<std::string> argv{NGPMPC_ROBOT,  "reach",
                                  "--bus",       "mock:" + bus_,
                                  "--esdf",      esdf_,
                                  "--goal",      goal,
                                  "--safe-z",    safe_z,
                                  "--json",      robotJson().string(),
                                  "--particles", std::to_string(NGPMPC_HIL_PARTICLES)};
    argv.insert(argv.end(), extra.begin(), extra.end());
    robot_ = std::make_unique<ChildProcess>(argv, (kOut / (bus_ + "-robot.log")).string());
  }
  fs::path robotJson() const { return kOut / (bus_ + "-robot.json"); }
  fs::path bridgeJson() const { return kOut / (bus_ + "-bridge.json"); }
  nlohmann::json stopBridge() {
    bridge_->signal(SIGTERM);
    EXPECT_EQ(bridge_->wait(10), 0) << bridge_->log();
    return readJson(bridgeJson());
  }
  Eigen::Vector3d tcpOf(const nlohmann::json& j) {
    return Eigen::Vector3d(j["tcp_final_m"][0].get<double>(), j["tcp_final_m"][1].get<double>(),
                           j["tcp_final_m"][2].get<double>());
  }
  // Deepest penetration of the arm's spheres into the true scene along the observed states.
  double maxPenetration() const {
    std::array<double, 7> q{};
    std::array<bool, 7> seen{};
    double worst = 0;
    std::vector<Eigen::Isometry3d> poses;
    std::vector<Eigen::Vector3d> centres;
    for (const auto& [t, m] : listener_->states()) {
      q[m.joint] = m.position_rad;
      seen[m.joint] = true;
      if (m.joint != 6 || !std::all_of(seen.begin(), seen.end(), [](bool b) { return b; }))
        continue;
      Eigen::VectorXd qv = Eigen::Map<const Eigen::VectorXd>(q.data(), 7);
      model_->linkPoses(qv, &poses);
      model_->sphereCentres(poses, &centres);
      for (int s : model_->environmentSpheres())
        worst = std::max(worst, model_->spheres()[s].radius_m - truth_->signedDistance(centres[s]));
    }
    return worst;
  }

  static sim::Scene* scene_;
  static sim::GroundTruth* truth_;
  static model::RobotModel* model_;
  static robot::EsdfMap* map_;
  static fs::path esdf_;
  static sim::AdmissiblePose *start_, *goal_;
  static sim::RunResult* reference_;
  std::string bus_;
  std::unique_ptr<bus::MockBusControl> control_;
  std::unique_ptr<Listener> listener_;
  std::unique_ptr<ChildProcess> bridge_, robot_;
};

sim::Scene* Hil::scene_ = nullptr;
sim::GroundTruth* Hil::truth_ = nullptr;
model::RobotModel* Hil::model_ = nullptr;
robot::EsdfMap* Hil::map_ = nullptr;
fs::path Hil::esdf_;
sim::AdmissiblePose* Hil::start_ = nullptr;
sim::AdmissiblePose* Hil::goal_ = nullptr;
sim::RunResult* Hil::reference_ = nullptr;

TEST_F(Hil, ReachOverTheBusEndsWhereTheInProcessSimulationEnds) {
  startBridge();
  startRobot();
  ASSERT_EQ(robot_->wait(60), 0) << robot_->log();
  const nlohmann::json r = readJson(robotJson());
  const Eigen::Vector3d tcp = tcpOf(r);
  const Eigen::Vector3d expected = reference_->tcp_path.back();
  std::printf(
      "over the bus: goal error %.2f mm (in-process %.2f mm), %.3f mm from the "
      "in-process end; worst jitter %.2f ms, %d deadline misses\n",
      10 * r["goal_error_cm"].get<double>(), 1000 * reference_->goal_error_m,
      1000 * (tcp - expected).norm(), r["loop"]["worst_jitter_ms"].get<double>(),
      r["loop"]["deadline_misses"].get<int>());
  const nlohmann::json b = stopBridge();
  EXPECT_EQ(b["crc_errors"], 0);
  if (!kTimingChecks) return;
  EXPECT_LE((tcp - expected).norm(), 1e-3);
  EXPECT_EQ(maxPenetration(), 0.0);
  EXPECT_EQ(b["rejected_commands"], 0);
  EXPECT_EQ(b["watchdog_trips"], 0);
}

TEST_F(Hil, ReachWithArrivalEndsOnceTheToolStaysAtTheGoal) {
  startBridge();
  startRobot({"--arrive-mm", "1", "--arrive-deg", "2"});
  ASSERT_EQ(robot_->wait(60), 0) << robot_->log();
  const nlohmann::json r = readJson(robotJson());
  stopBridge();
  std::printf("arrival: %s after %d of 500 steps, goal error %.3f cm\n",
              r["arrived"].get<bool>() ? "arrived" : "not arrived", r["steps"].get<int>(),
              r["goal_error_cm"].get<double>());
  EXPECT_TRUE(r["completed"].get<bool>());
  if (r["arrived"].get<bool>()) {
    EXPECT_LT(r["steps"].get<int>(), 500);
    // Within 1 mm when it ended; braking to rest moves it a fraction of that.
    EXPECT_LE(r["goal_error_cm"].get<double>(), 0.15);
  } else {
    EXPECT_EQ(r["steps"].get<int>(), 500);
  }
  if (!kTimingChecks) return;  // an overrunning controller may not settle in time
  EXPECT_TRUE(r["arrived"].get<bool>()) << r.dump();
  EXPECT_EQ(maxPenetration(), 0.0);
}

TEST_F(Hil, ClientKilledDrivesRestWithinWatchdogPlusBrakingTime) {
  startBridge();
  startRobot();
  ASSERT_GE(listener_->waitFor(moving, 40), 0) << robot_->log();
  const int64_t t_kill = monotonicNs();
  robot_->signal(SIGKILL);
  // Braking time at maximum deceleration from the speeds at the kill.
  double braking_s = 0;
  std::array<double, 7> v{};
  for (const auto& [t, m] : listener_->states()) v[m.joint] = m.velocity_rad_s;
  for (int j = 0; j < 7; ++j)
    braking_s = std::max(braking_s, std::abs(v[j]) / model_->limits().acceleration[j]);
  const int64_t t_rest = listener_->waitFor(allAtRestHolding, 5.0, t_kill);
  ASSERT_GE(t_rest, 0);
  const double ms = (t_rest - t_kill) * 1e-6;
  const double bound_ms = 100 + 1000 * braking_s;
  std::printf(
      "at rest and holding %.1f ms after the kill (bound %.1f ms + one 5 ms state period)\n", ms,
      bound_ms);
  EXPECT_LE(ms, bound_ms + 5 + 3);  // + one state period and scheduling
  const nlohmann::json b = stopBridge();
  EXPECT_EQ(b["watchdog_trips"], 7);
}

TEST_F(Hil, BridgeKilledClientDetectsWithin50msAndStopsCommanding) {
  startBridge();
  startRobot();
  ASSERT_GE(listener_->waitFor(moving, 40), 0) << robot_->log();
  const int64_t t_kill = monotonicNs();
  bridge_->signal(SIGKILL);
  ASSERT_EQ(bridge_->wait(5), 128 + SIGKILL);
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  robot_->signal(SIGTERM);
  EXPECT_EQ(robot_->wait(10), 3) << robot_->log();  // ended without completing the reach
  const nlohmann::json r = readJson(robotJson());
  const int64_t t_detect = r["bus"]["last_stale_detected_ns"];
  const int64_t t_due = r["bus"]["last_stale_due_ns"];
  const double ms = (t_detect - t_kill) * 1e-6, due_ms = (t_due - t_kill) * 1e-6,
               late_ms = (t_detect - t_due) * 1e-6;
  std::printf(
      "bridge loss detected %.1f ms after the kill: due %.1f ms after it (the last "
      "state + 50 ms), seen %.2f ms after that (the receive thread's wake-up)\n",
      ms, due_ms, late_ms);
  EXPECT_GT(ms, 0);
  // The logic: stale 50 ms after the last state, which came before the kill (or within the
  // moment the signal takes to land: 1 ms allowed for it). Under the sanitizers the robot's
  // receive thread can take a frame already on the bus several ms after the kill (54.3 ms seen
  // once in CI), so there the state's arrival is bounded as loosely as the wake-up below.
  const double arrival_ms = kTimingChecks ? 1.0 : 10.0;
  EXPECT_LE(due_ms, 50.0 + arrival_ms);
  // The wake-up: scheduling on this shared machine, bounded loosely.
  EXPECT_GE(late_ms, 0.0);
  EXPECT_LE(late_ms, 10.0);
  EXPECT_GE(r["interruptions"], 1);
  // No motion command after the detection (one control period to act on it).
  int late_commands = 0;
  for (const Observed& o : listener_->frames()) {
    const uint32_t id = o.frame.can_id & CAN_SFF_MASK;
    if (id >= bus::kJointCommandBaseId && id < bus::kJointCommandBaseId + 7 &&
        o.t_ns > t_detect + 20'000'000)
      ++late_commands;
  }
  EXPECT_EQ(late_commands, 0);
  EXPECT_NE(robot_->log().find("joint states stale"), std::string::npos);
}

TEST_F(Hil, ReachSucceedsWithOnePercentCorruptedAndDroppedFrames) {
  bus::MockBusFaults f;
  f.drop_rate = 0.01;
  f.corrupt_rate = 0.01;
  control_->setFaults(f);
  startBridge();
  startRobot();
  ASSERT_EQ(robot_->wait(60), 0) << robot_->log();
  const nlohmann::json r = readJson(robotJson());
  std::printf("with faults: goal error %.2f mm, state CRC errors seen by the robot %d\n",
              10 * r["goal_error_cm"].get<double>(), r["bus"]["crc_errors"].get<int>());
  EXPECT_GT(r["bus"]["crc_errors"].get<int>(), 0);
  const nlohmann::json b = stopBridge();
  EXPECT_GT(b["crc_errors"].get<int>(), 0);
  EXPECT_GT(control_->stats().dropped, 0u);
  if (!kTimingChecks) return;
  EXPECT_LE(r["goal_error_cm"].get<double>(), 1.0);
  EXPECT_EQ(maxPenetration(), 0.0);
  EXPECT_EQ(b["faults"], 0);
}

TEST_F(Hil, PartitionStopsAndHoldsThenMotionResumes) {
  startBridge();
  startRobot();
  ASSERT_GE(listener_->waitFor(moving, 40), 0) << robot_->log();
  const int64_t t0 = monotonicNs();
  control_->partition(200);
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  // The first states after the partition: every drive holding (watchdog), disabled.
  const int64_t t_after = listener_->waitFor(
      [](const auto& s) {
        for (const auto& m : s)
          if (!m.holding || m.state != DriveState::kDisabled) return false;
        return true;
      },
      1.0, t0 + 200'000'000);
  ASSERT_GE(t_after, 0);
  ASSERT_EQ(robot_->wait(60), 0) << robot_->log();
  const nlohmann::json r = readJson(robotJson());
  EXPECT_GE(r["interruptions"].get<int>(), 1);
  if (kTimingChecks) {
    EXPECT_LE(r["goal_error_cm"].get<double>(), 1.0) << robot_->log();
  }
  EXPECT_NE(robot_->log().find("motion resumed"), std::string::npos);
  const nlohmann::json b = stopBridge();
  EXPECT_EQ(b["watchdog_trips"], 7);
}

TEST_F(Hil, RogueClientNeverMovesDrivesOutsideTheirLimits) {
  startBridge();
  bus::CanTransport& rogue = listener_->endpoint();
  const model::JointLimits& lim = model_->limits();
  auto request = [&](bus::DriveRequest r, uint8_t counter) {
    bus::DriveControlMsg m;
    m.request.fill(r);
    can_frame f;
    bus::encode(m, counter, &f);
    rogue.send(f);
  };
  request(bus::DriveRequest::kEnable, 0);
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(0, 1);
  uint8_t counter[7] = {};
  uint8_t control_counter = 1;
  Eigen::VectorXd ramp = start_->q;
  for (int k = 0; k < 400; ++k) {  // 2 s at 200 Hz
    for (int j = 0; j < 7; ++j) {
      can_frame f;
      // Bad commands alternate with valid ones (so that the drives keep moving), and every
      // 100 cycles three bad ones in a row fault the drives (re-enabled every 50 cycles).
      const int kind = (k % 100 >= 97) ? 4 : (k % 2 == 1 ? 5 : (k / 2) % 3);
      if (kind == 0) {  // out of limits, far beyond
        bus::encode(bus::JointCommandMsg{j, (u(rng) < 0.5 ? -8 : 8) * u(rng), 5 * (u(rng) - 0.5)},
                    counter[j], &f);
      } else if (kind == 1) {  // jumps from limit to limit
        bus::encode(bus::JointCommandMsg{j, k % 4 == 0 ? lim.lower[j] : lim.upper[j], 0},
                    counter[j], &f);
      } else if (kind == 2 || kind == 4) {  // raw garbage payload (what a NaN becomes), right CRC
        f = can_frame{};
        f.can_id = bus::kJointCommandBaseId + j;
        f.len = 8;
        for (int b = 0; b < 8; ++b) f.data[b] = uint8_t(rng());
        bus::e2eProtect(f.can_id, counter[j], f.data);
      } else {  // valid steps that drive into the upper limit at full speed and stay there
        ramp[j] = std::min(ramp[j] + lim.velocity[j] * 0.005, lim.upper[j]);
        bus::encode(bus::JointCommandMsg{j, ramp[j], lim.velocity[j]}, counter[j], &f);
      }
      counter[j] = (counter[j] + 1) % 15;
      rogue.send(f);
    }
    if (k % 50 == 0) {  // keep re-enabling faulted drives
      request(bus::DriveRequest::kFaultReset, control_counter++ % 15);
      request(bus::DriveRequest::kEnable, control_counter++ % 15);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  const auto states = listener_->states();
  ASSERT_GT(states.size(), 7u * 100);
  double worst_pos = 0, worst_vel = 0, moved = 0;
  for (const auto& [t, m] : states) {
    const int j = m.joint;
    worst_pos = std::max({worst_pos, lim.lower[j] - m.position_rad, m.position_rad - lim.upper[j]});
    worst_vel = std::max(worst_vel, std::abs(m.velocity_rad_s) - lim.velocity[j]);
    moved = std::max(moved, std::abs(m.position_rad - start_->q[j]));
  }
  std::printf(
      "rogue client: worst excess over position limits %.2e rad, over velocity limits "
      "%.2e rad/s; largest motion %.3f rad\n",
      worst_pos, worst_vel, moved);
  EXPECT_LE(worst_pos, 1e-5);  // the state's resolution
  EXPECT_LE(worst_vel, 1e-4);
  EXPECT_GT(moved, 0.05);  // the valid part of the commands did move the drives
  const nlohmann::json b = stopBridge();
  EXPECT_GT(b["rejected_commands"].get<int>(), 0);
  EXPECT_GT(b["faults"].get<int>(), 0);
}

TEST_F(Hil, EmergencyStopStopsEveryDriveWithinOneStatePeriod) {
  startBridge();
  startRobot();
  ASSERT_GE(listener_->waitFor(moving, 40), 0) << robot_->log();
  can_frame f;
  ASSERT_TRUE(bus::encode(bus::EmergencyStopMsg{3, 1}, 0, &f));
  const int64_t t_stop = monotonicNs();
  ASSERT_TRUE(listener_->endpoint().send(f));
  const int64_t t_stopped = listener_->waitFor(
      [](const auto& s) {
        for (const auto& m : s)
          if (m.state != DriveState::kEmergencyStop || m.velocity_rad_s != 0) return false;
        return true;
      },
      1.0, t_stop);
  ASSERT_GE(t_stopped, 0);
  const double ms = (t_stopped - t_stop) * 1e-6;
  std::printf("every drive stopped %.2f ms after the emergency stop frame\n", ms);
  EXPECT_LE(ms, 5.0);
  // The robot sees it and does not clear it.
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  robot_->signal(SIGTERM);
  EXPECT_EQ(robot_->wait(10), 3);
  EXPECT_NE(robot_->log().find("emergency stop: holding"), std::string::npos) << robot_->log();
  const auto last = listener_->states();
  EXPECT_EQ(last.back().second.state, DriveState::kEmergencyStop);

  // A restarted robot does not release the latch: it refuses to move, and the drives stay
  // stopped. Only the operator's clear-estop releases them (to Disabled, holding).
  const int64_t t_restart = monotonicNs();
  startRobot();
  EXPECT_EQ(robot_->wait(30), 1) << robot_->log();
  EXPECT_NE(robot_->log().find("latched emergency stop"), std::string::npos) << robot_->log();
  EXPECT_NE(robot_->log().find("clear-estop"), std::string::npos) << robot_->log();
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  for (const auto& [t, m] : listener_->states()) {
    if (t <= t_restart) continue;
    ASSERT_TRUE(m.state == DriveState::kEmergencyStop && m.velocity_rad_s == 0)
        << "drive " << m.joint + 1 << " left the emergency stop";
  }
  ChildProcess clear({NGPMPC_ROBOT, "clear-estop", "--bus", "mock:" + bus_, "--reason",
                      "cell inspected by the test", "--reason-code", "42"},
                     (kOut / (bus_ + "-clear.log")).string());
  EXPECT_EQ(clear.wait(20), 0) << clear.log();
  EXPECT_NE(clear.log().find("cell inspected by the test"), std::string::npos) << clear.log();
  const int64_t t_cleared = listener_->waitFor(
      [](const auto& s) {
        for (const auto& m : s)
          if (m.state != DriveState::kDisabled) return false;
        return true;
      },
      2.0, t_restart);
  EXPECT_GE(t_cleared, 0);
  const nlohmann::json b = stopBridge();
  EXPECT_EQ(b["emergency_stop_clears"], 1);
  EXPECT_NE(bridge_->log().find("emergency stop cleared by node 3, reason 42"), std::string::npos)
      << bridge_->log();
}

}  // namespace
}  // namespace ngpmpc
