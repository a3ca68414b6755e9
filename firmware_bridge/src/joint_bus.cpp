#include "ngpmpc/bus/joint_bus.h"

#include <cmath>
#include <cstdlib>
#include <cstring>

#include "ngpmpc/bus/e2e.h"

namespace ngpmpc::bus {
namespace {

SignalSpec crcSignal() { return {"E2E_CRC", 0, 8, false, 1, 0, 0, 255, ""}; }
SignalSpec counterSignal() { return {"E2E_Counter", 8, 4, false, 1, 0, 0, 14, ""}; }

std::vector<MessageSpec> buildSpecs() {
  std::vector<MessageSpec> m;
  m.push_back({"EmergencyStop",
               kEmergencyStopId,
               8,
               "Master",
               {crcSignal(),
                counterSignal(),
                {"Source", 16, 8, false, 1, 0, 0, 255, ""},
                {"Reason", 24, 8, false, 1, 0, 0, 255, ""}}});
  m.push_back({"ClearEmergencyStop",
               kClearEmergencyStopId,
               8,
               "Master",
               {crcSignal(),
                counterSignal(),
                {"Source", 16, 8, false, 1, 0, 0, 255, ""},
                {"Reason", 24, 8, false, 1, 0, 0, 255, ""},
                {"Key", 32, 16, false, 1, 0, 0, 65535, ""}}});
  MessageSpec control{"DriveControl", kDriveControlId, 8, "Master", {crcSignal(), counterSignal()}};
  for (int j = 0; j < kJoints; ++j)
    control.signals.push_back(
        {"Request_" + std::to_string(j + 1), 16 + 2 * j, 2, false, 1, 0, 0, 3, ""});
  m.push_back(control);
  // Commands: 1 urad and 10 urad/s steps; ranges cover any revolute joint within +-8 rad.
  for (int j = 0; j < kJoints; ++j)
    m.push_back({"JointCommand_" + std::to_string(j + 1),
                 kJointCommandBaseId + uint32_t(j),
                 8,
                 "Master",
                 {crcSignal(),
                  counterSignal(),
                  {"Position", 16, 24, true, 1e-6, 0, -8.388608, 8.388607, "rad"},
                  {"Velocity", 40, 20, true, 1e-5, 0, -5.24288, 5.24287, "rad/s"}}});
  // States: 10 urad, 0.1 mrad/s and 0.05 N m steps.
  for (int j = 0; j < kJoints; ++j)
    m.push_back({"JointState_" + std::to_string(j + 1),
                 kJointStateBaseId + uint32_t(j),
                 8,
                 "Bridge",
                 {crcSignal(),
                  counterSignal(),
                  {"DriveState", 12, 2, false, 1, 0, 0, 3, ""},
                  {"Holding", 14, 1, false, 1, 0, 0, 1, ""},
                  {"LimitActive", 15, 1, false, 1, 0, 0, 1, ""},
                  {"Position", 16, 20, true, 1e-5, 0, -5.24288, 5.24287, "rad"},
                  {"Velocity", 36, 16, true, 1e-4, 0, -3.2768, 3.2767, "rad/s"},
                  {"Torque", 52, 12, true, 0.05, 0, -102.4, 102.35, "N.m"}}});
  struct Beat {
    const char* name;
    uint32_t id;
    const char* sender;
  };
  for (const Beat& b : {Beat{"MasterHeartbeat", kMasterHeartbeatId, "Master"},
                        Beat{"BridgeHeartbeat", kBridgeHeartbeatId, "Bridge"}})
    m.push_back({b.name,
                 b.id,
                 8,
                 b.sender,
                 {crcSignal(),
                  counterSignal(),
                  {"NodeState", 16, 8, false, 1, 0, 0, 3, ""},
                  {"Uptime", 24, 32, false, 1, 0, 0, 4294967295.0, "ms"}}});
  m.push_back({"BridgeDiagnostics",
               kBridgeDiagnosticsId,
               8,
               "Bridge",
               {crcSignal(),
                counterSignal(),
                {"CrcErrors", 16, 16, false, 1, 0, 0, 65535, ""},
                {"SequenceErrors", 32, 16, false, 1, 0, 0, 65535, ""},
                {"RejectedCommands", 48, 16, false, 1, 0, 0, 65535, ""}}});
  return m;
}

bool frameIs(const can_frame& f, uint32_t id) {
  return (f.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG)) == 0 &&
         (f.can_id & CAN_SFF_MASK) == id && f.len == 8;
}

// Fills a frame from (signal name, value) pairs of message `id`; then E2E protection.
template <size_t N>
bool encodeFields(uint32_t id, uint8_t counter,
                  const std::array<std::pair<const char*, double>, N>& v, can_frame* f) {
  const MessageSpec* spec = findMessage(id);
  uint64_t bits = 0;
  for (const auto& [name, value] : v)
    if (!writeSignal(value, spec->signal(name), &bits)) return false;
  std::memset(f, 0, sizeof(*f));
  f->can_id = id;
  f->len = 8;
  setPayloadBits(bits, f);
  e2eProtect(id, counter, f->data);
  return true;
}

double field(const can_frame& f, uint32_t id, const char* name) {
  return readSignal(payloadBits(f), findMessage(id)->signal(name));
}

}  // namespace

const SignalSpec& MessageSpec::signal(const std::string& n) const {
  for (const SignalSpec& s : signals)
    if (s.name == n) return s;
  std::abort();  // a codec bug: every name used here is in the table
}

const std::vector<MessageSpec>& messageSpecs() {
  static const std::vector<MessageSpec> specs = buildSpecs();
  return specs;
}

const MessageSpec* findMessage(uint32_t id) {
  for (const MessageSpec& m : messageSpecs())
    if (m.id == id) return &m;
  return nullptr;
}

uint64_t payloadBits(const can_frame& f) {
  uint64_t bits = 0;
  for (int i = 0; i < 8; ++i) bits |= uint64_t(f.data[i]) << (8 * i);
  return bits;
}

void setPayloadBits(uint64_t bits, can_frame* f) {
  for (int i = 0; i < 8; ++i) f->data[i] = uint8_t(bits >> (8 * i));
}

double readSignal(uint64_t bits, const SignalSpec& s) {
  const uint64_t mask = s.length == 64 ? ~0ull : ((1ull << s.length) - 1);
  uint64_t raw = (bits >> s.start_bit) & mask;
  int64_t value = int64_t(raw);
  if (s.is_signed && (raw >> (s.length - 1)) & 1) value = int64_t(raw | ~mask);
  return double(value) * s.factor + s.offset;
}

bool writeSignal(double value, const SignalSpec& s, uint64_t* bits) {
  if (!std::isfinite(value) || value < s.minimum || value > s.maximum) return false;
  const int64_t raw = std::llround((value - s.offset) / s.factor);
  const uint64_t mask = s.length == 64 ? ~0ull : ((1ull << s.length) - 1);
  *bits = (*bits & ~(mask << s.start_bit)) | ((uint64_t(raw) & mask) << s.start_bit);
  return true;
}

const char* toString(DriveState s) {
  switch (s) {
    case DriveState::kDisabled:
      return "disabled";
    case DriveState::kEnabled:
      return "enabled";
    case DriveState::kFault:
      return "fault";
    case DriveState::kEmergencyStop:
      return "emergency stop";
  }
  return "?";
}

bool encode(const JointCommandMsg& m, uint8_t counter, can_frame* f) {
  if (m.joint < 0 || m.joint >= kJoints) return false;
  return encodeFields<2>(kJointCommandBaseId + uint32_t(m.joint), counter,
                         {{{"Position", m.position_rad}, {"Velocity", m.velocity_rad_s}}}, f);
}

bool encode(const JointStateMsg& m, uint8_t counter, can_frame* f) {
  if (m.joint < 0 || m.joint >= kJoints) return false;
  return encodeFields<6>(kJointStateBaseId + uint32_t(m.joint), counter,
                         {{{"DriveState", double(m.state)},
                           {"Holding", m.holding ? 1.0 : 0.0},
                           {"LimitActive", m.limit_active ? 1.0 : 0.0},
                           {"Position", m.position_rad},
                           {"Velocity", m.velocity_rad_s},
                           {"Torque", m.torque_nm}}},
                         f);
}

bool encode(const DriveControlMsg& m, uint8_t counter, can_frame* f) {
  std::array<std::pair<const char*, double>, kJoints> v;
  static const char* names[kJoints] = {"Request_1", "Request_2", "Request_3", "Request_4",
                                       "Request_5", "Request_6", "Request_7"};
  for (int j = 0; j < kJoints; ++j) v[j] = {names[j], double(m.request[j])};
  return encodeFields<kJoints>(kDriveControlId, counter, v, f);
}

bool encode(const EmergencyStopMsg& m, uint8_t counter, can_frame* f) {
  return encodeFields<2>(kEmergencyStopId, counter,
                         {{{"Source", double(m.source)}, {"Reason", double(m.reason)}}}, f);
}

bool encode(const ClearEmergencyStopMsg& m, uint8_t counter, can_frame* f) {
  return encodeFields<3>(
      kClearEmergencyStopId, counter,
      {{{"Source", double(m.source)}, {"Reason", double(m.reason)}, {"Key", double(m.key)}}}, f);
}

bool encode(const HeartbeatMsg& m, bool from_bridge, uint8_t counter, can_frame* f) {
  return encodeFields<2>(from_bridge ? kBridgeHeartbeatId : kMasterHeartbeatId, counter,
                         {{{"NodeState", double(m.state)}, {"Uptime", double(m.uptime_ms)}}}, f);
}

bool encode(const DiagnosticsMsg& m, uint8_t counter, can_frame* f) {
  auto sat = [](uint32_t v) { return double(v > 65535 ? 65535 : v); };
  return encodeFields<3>(kBridgeDiagnosticsId, counter,
                         {{{"CrcErrors", sat(m.crc_errors)},
                           {"SequenceErrors", sat(m.sequence_errors)},
                           {"RejectedCommands", sat(m.rejected_commands)}}},
                         f);
}

bool decode(const can_frame& f, JointCommandMsg* m) {
  const uint32_t id = f.can_id & CAN_SFF_MASK;
  if (id < kJointCommandBaseId || id >= kJointCommandBaseId + kJoints || !frameIs(f, id))
    return false;
  m->joint = int(id - kJointCommandBaseId);
  m->position_rad = field(f, id, "Position");
  m->velocity_rad_s = field(f, id, "Velocity");
  return true;
}

bool decode(const can_frame& f, JointStateMsg* m) {
  const uint32_t id = f.can_id & CAN_SFF_MASK;
  if (id < kJointStateBaseId || id >= kJointStateBaseId + kJoints || !frameIs(f, id)) return false;
  m->joint = int(id - kJointStateBaseId);
  m->state = DriveState(int(field(f, id, "DriveState")));
  m->holding = field(f, id, "Holding") != 0;
  m->limit_active = field(f, id, "LimitActive") != 0;
  m->position_rad = field(f, id, "Position");
  m->velocity_rad_s = field(f, id, "Velocity");
  m->torque_nm = field(f, id, "Torque");
  return true;
}

bool decode(const can_frame& f, DriveControlMsg* m) {
  if (!frameIs(f, kDriveControlId)) return false;
  const uint64_t bits = payloadBits(f);
  for (int j = 0; j < kJoints; ++j) m->request[j] = DriveRequest((bits >> (16 + 2 * j)) & 3);
  return true;
}

bool decode(const can_frame& f, EmergencyStopMsg* m) {
  if (!frameIs(f, kEmergencyStopId)) return false;
  m->source = f.data[2];
  m->reason = f.data[3];
  return true;
}

bool decode(const can_frame& f, ClearEmergencyStopMsg* m) {
  if (!frameIs(f, kClearEmergencyStopId)) return false;
  m->source = uint8_t(field(f, kClearEmergencyStopId, "Source"));
  m->reason = uint8_t(field(f, kClearEmergencyStopId, "Reason"));
  m->key = uint16_t(field(f, kClearEmergencyStopId, "Key"));
  return true;
}

bool decode(const can_frame& f, HeartbeatMsg* m) {
  const uint32_t id = f.can_id & CAN_SFF_MASK;
  if (!frameIs(f, kMasterHeartbeatId) && !frameIs(f, kBridgeHeartbeatId)) return false;
  m->state = NodeState(int(field(f, id, "NodeState")) & 3);
  m->uptime_ms = uint32_t(field(f, id, "Uptime"));
  return true;
}

bool decode(const can_frame& f, DiagnosticsMsg* m) {
  if (!frameIs(f, kBridgeDiagnosticsId)) return false;
  m->crc_errors = uint32_t(field(f, kBridgeDiagnosticsId, "CrcErrors"));
  m->sequence_errors = uint32_t(field(f, kBridgeDiagnosticsId, "SequenceErrors"));
  m->rejected_commands = uint32_t(field(f, kBridgeDiagnosticsId, "RejectedCommands"));
  return true;
}

int worstCaseFrameBits(int dlc) { return 47 + 8 * dlc + (34 + 8 * dlc - 1) / 4; }

}  // namespace ngpmpc::bus
