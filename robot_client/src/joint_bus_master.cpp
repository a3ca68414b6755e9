#include "ngpmpc/robot/joint_bus_master.h"
#include "ngpmpc/common/clock.h"

#include <chrono>
#include <cmath>
#include <stdexcept>

namespace ngpmpc::robot {

std::string JointBusMasterOptions::validate() const {
  if (!std::isfinite(stale_ms) || stale_ms < 5 || stale_ms > 10000)
    return "stale_ms must be within [5, 10000] ms, got " + std::to_string(stale_ms);
  return {};
}

const char* toString(BusHealth h) {
  switch (h) {
    case BusHealth::kWaiting:
      return "waiting for joint states";
    case BusHealth::kOk:
      return "ok";
    case BusHealth::kStale:
      return "joint states stale";
    case BusHealth::kDriveFault:
      return "drive fault";
  }
  return "?";
}

JointBusMaster::JointBusMaster(bus::CanTransport& bus, const model::JointLimits& limits,
                               const JointBusMasterOptions& options,
                               std::function<void(const std::string&)> log)
    : bus_(bus), limits_(limits), options_(options), log_(std::move(log)) {
  if (std::string e = options.validate(); !e.empty())
    throw std::invalid_argument("joint bus master: " + e);
  if (limits.lower.size() != bus::kJoints)
    throw std::invalid_argument("joint bus master: the joint bus carries " +
                                std::to_string(bus::kJoints) + " joints, the robot has " +
                                std::to_string(limits.lower.size()));
  bus::messageSpecs();  // build the codec's table now, not in the control loop
}

JointBusMaster::~JointBusMaster() { stop(); }

void JointBusMaster::start() {
  if (running_.exchange(true)) return;
  thread_ = std::thread([this] { receiveLoop(); });
}

void JointBusMaster::stop() {
  running_ = false;
  if (thread_.joinable()) thread_.join();
}

void JointBusMaster::receiveLoop() {
  const int64_t stale_ns = int64_t(options_.stale_ms * 1e6);
  while (running_.load()) {
    // Wake at the latest when the oldest state would go stale, so that the loss is seen at once.
    int64_t deadline = monotonicNs() + 10'000'000;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      bool all = true;
      int64_t oldest = INT64_MAX;
      for (int64_t t : states_.received_ns) {
        all = all && t > 0;
        oldest = std::min(oldest, t);
      }
      if (all && !stale_) deadline = std::min(deadline, oldest + stale_ns + 1000);
    }
    bus::ReceivedFrame rx;
    const bus::ReceiveStatus s = bus_.receive(&rx, deadline);
    const int64_t now = monotonicNs();
    if (s == bus::ReceiveStatus::kFailed) {  // the interface is down: do not spin
      if (!failed_reported_ && log_) log_("bus " + bus_.name() + ": receive failed");
      failed_reported_ = true;
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
      continue;
    }
    failed_reported_ = false;
    // What happened, decided under the lock; the words are made after it (they allocate).
    enum class Event { kNone, kBusState, kStale, kFresh } event = Event::kNone;
    int event_joint = 0;
    int64_t event_age_ms = 0;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (s == bus::ReceiveStatus::kFrame) {
        const uint32_t id = rx.frame.can_id & CAN_SFF_MASK;
        bus::JointStateMsg m;
        if (id >= bus::kJointStateBaseId && id < bus::kJointStateBaseId + bus::kJoints) {
          const int j = int(id - bus::kJointStateBaseId);
          const bus::E2eStatus e = checkers_[j].check(id, rx.frame.data);
          if (e == bus::E2eStatus::kBadCrc || !bus::decode(rx.frame, &m)) {
            ++counters_.crc_errors;
          } else if (e == bus::E2eStatus::kRepeated) {
            ++counters_.duplicates;
          } else if (e == bus::E2eStatus::kWrongSequence) {
            ++counters_.sequence_errors;
          } else {
            ++counters_.states;
            states_.q[j] = m.position_rad;
            states_.qd[j] = m.velocity_rad_s;
            states_.state[j] = m.state;
            states_.holding[j] = m.holding;
            states_.received_ns[j] = now;
          }
        }
      } else if (s == bus::ReceiveStatus::kErrorFrame) {
        event = Event::kBusState;
      }
      // Staleness, decided here so that it is seen within the receive wake-up, not a control
      // period later.
      bool all = true;
      int64_t oldest = INT64_MAX;
      int oldest_joint = 0;
      for (int j = 0; j < bus::kJoints; ++j) {
        all = all && states_.received_ns[j] > 0;
        if (states_.received_ns[j] < oldest) {
          oldest = states_.received_ns[j];
          oldest_joint = j;
        }
      }
      const bool stale = all && now - oldest > stale_ns;
      if (stale && !stale_) {
        ++counters_.stale_events;
        counters_.last_stale_detected_ns = now;
        counters_.last_stale_due_ns = oldest + stale_ns;
        event = Event::kStale;
        event_joint = oldest_joint;
        event_age_ms = (now - oldest) / 1'000'000;
      } else if (!stale && stale_) {
        event = Event::kFresh;
      }
      stale_ = stale;
    }
    if (!log_ || event == Event::kNone) continue;
    if (event == Event::kBusState)
      log_("bus " + bus_.name() + " is " + bus::toString(bus_.state()));
    else if (event == Event::kStale)
      log_("joint states stale: joint " + std::to_string(event_joint + 1) + " last seen " +
           std::to_string(event_age_ms) + " ms ago (limit " +
           std::to_string(int(options_.stale_ms)) + " ms)");
    else
      log_("joint states fresh again");
  }
}

void JointBusMaster::latest(JointBusStates* out) const {
  std::lock_guard<std::mutex> lock(mutex_);
  *out = states_;
}

BusHealth JointBusMaster::health(int64_t now) const {
  std::lock_guard<std::mutex> lock(mutex_);
  const int64_t stale_ns = int64_t(options_.stale_ms * 1e6);
  bool fault = false;
  for (int j = 0; j < bus::kJoints; ++j) {
    if (states_.received_ns[j] == 0) return BusHealth::kWaiting;
    if (now - states_.received_ns[j] > stale_ns) return BusHealth::kStale;
    fault = fault || states_.state[j] == bus::DriveState::kFault ||
            states_.state[j] == bus::DriveState::kEmergencyStop;
  }
  return fault ? BusHealth::kDriveFault : BusHealth::kOk;
}

bool JointBusMaster::allIn(bus::DriveState s) const {
  std::lock_guard<std::mutex> lock(mutex_);
  for (bus::DriveState d : states_.state)
    if (d != s) return false;
  return true;
}

bool JointBusMaster::send(const can_frame& f) {
  if (bus_.send(f)) return true;
  std::lock_guard<std::mutex> lock(mutex_);
  ++counters_.send_failures;
  return false;
}

bool JointBusMaster::sendCommand(const Eigen::VectorXd& q, const Eigen::VectorXd& qd) {
  bool ok = q.size() == bus::kJoints && qd.size() == bus::kJoints;
  for (int j = 0; ok && j < bus::kJoints; ++j)
    ok = std::isfinite(q[j]) && std::isfinite(qd[j]) && q[j] >= limits_.lower[j] &&
         q[j] <= limits_.upper[j] && std::abs(qd[j]) <= limits_.velocity[j];
  can_frame frames[bus::kJoints];
  for (int j = 0; ok && j < bus::kJoints; ++j)
    ok = bus::encode(bus::JointCommandMsg{j, q[j], qd[j]}, command_counter_[j], &frames[j]);
  if (!ok) {
    std::lock_guard<std::mutex> lock(mutex_);
    ++counters_.commands_refused;
    return false;
  }
  bool sent = true;
  for (int j = 0; j < bus::kJoints; ++j) {
    command_counter_[j] = uint8_t((command_counter_[j] + 1) % bus::kCounterModulo);
    sent = send(frames[j]) && sent;
  }
  std::lock_guard<std::mutex> lock(mutex_);
  ++counters_.commands_sent;
  return sent;
}

bool JointBusMaster::sendRequest(bus::DriveRequest r) {
  bus::DriveControlMsg m;
  m.request.fill(r);
  can_frame f;
  if (!bus::encode(m, control_counter_, &f)) return false;
  control_counter_ = uint8_t((control_counter_ + 1) % bus::kCounterModulo);
  return send(f);
}

bool JointBusMaster::sendEmergencyStop(uint8_t reason) {
  can_frame f;
  if (!bus::encode(bus::EmergencyStopMsg{1, reason}, estop_counter_, &f)) return false;
  estop_counter_ = uint8_t((estop_counter_ + 1) % bus::kCounterModulo);
  return send(f);
}

bool JointBusMaster::sendClearEmergencyStop(uint8_t reason) {
  can_frame f;
  bus::ClearEmergencyStopMsg m;
  m.reason = reason;
  if (!bus::encode(m, clear_counter_, &f)) return false;
  clear_counter_ = uint8_t((clear_counter_ + 1) % bus::kCounterModulo);
  return send(f);
}

bool JointBusMaster::sendHeartbeat(bus::NodeState state, uint32_t uptime_ms) {
  can_frame f;
  if (!bus::encode(bus::HeartbeatMsg{state, uptime_ms}, /*from_bridge=*/false, heartbeat_counter_,
                   &f))
    return false;
  heartbeat_counter_ = uint8_t((heartbeat_counter_ + 1) % bus::kCounterModulo);
  return send(f);
}

JointBusMasterCounters JointBusMaster::counters() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return counters_;
}

}  // namespace ngpmpc::robot
