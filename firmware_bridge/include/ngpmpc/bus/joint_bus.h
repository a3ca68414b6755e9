#pragma once
// The joint bus (proto/joint_bus.dbc): classical CAN at 1 Mbit/s, 8-byte frames, 11-bit
// identifiers, little-endian (Intel) signals, every frame protected by e2e.h (CRC in byte 0,
// alive counter in byte 1's low nibble). The signal table below is the codec; a test parses the
// DBC file and checks that both agree on every message and signal.
//
// Frames (lower identifier = higher priority on the bus):
//   0x010 EmergencyStop      any node -> all     on demand (latched in every drive)
//   0x011 ClearEmergencyStop operator -> all     on demand (the only way out of the latch)
//   0x050 DriveControl       master -> drives    on demand (enable / disable / fault reset)
//   0x101..0x107 JointCommand_<j>  master -> drive j   at the control rate (50 Hz)
//   0x181..0x187 JointState_<j>    drive j -> master   at the state rate (200 Hz)
//   0x700 MasterHeartbeat    master -> all       10 Hz
//   0x701 BridgeHeartbeat    bridge -> all       10 Hz
//   0x702 BridgeDiagnostics  bridge -> all       10 Hz (E2E rejection and watchdog counters)
// The bus-load arithmetic is in docs/JOINT_BUS.md.

#include <linux/can.h>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace ngpmpc::bus {

constexpr int kJoints = 7;
constexpr uint32_t kEmergencyStopId = 0x010;
constexpr uint32_t kClearEmergencyStopId = 0x011;
/// The Key a ClearEmergencyStop frame must carry: a stray or corrupted frame of another
/// message at this identifier does not clear a latched stop.
constexpr uint16_t kClearEmergencyStopKey = 0xC1EA;
constexpr uint32_t kDriveControlId = 0x050;
constexpr uint32_t kJointCommandBaseId = 0x101;  ///< + joint index 0..6
constexpr uint32_t kJointStateBaseId = 0x181;    ///< + joint index 0..6
constexpr uint32_t kMasterHeartbeatId = 0x700;
constexpr uint32_t kBridgeHeartbeatId = 0x701;
constexpr uint32_t kBridgeDiagnosticsId = 0x702;

/// One signal as the DBC states it: Intel byte order, `start_bit` is the least significant bit.
struct SignalSpec {
  std::string name;
  int start_bit = 0;
  int length = 0;
  bool is_signed = false;
  double factor = 1, offset = 0;
  double minimum = 0, maximum = 0;  ///< physical range
  std::string unit;
};

struct MessageSpec {
  std::string name;
  uint32_t id = 0;
  int dlc = 8;
  std::string sender;
  std::vector<SignalSpec> signals;  ///< every signal, E2E_CRC and E2E_Counter included
  const SignalSpec& signal(const std::string& name) const;  ///< aborts if absent (a bug)
};

/// Every message of the bus, in identifier order.
const std::vector<MessageSpec>& messageSpecs();
/// The message with identifier `id`, or null.
const MessageSpec* findMessage(uint32_t id);

/// Raw field access on the 64-bit little-endian payload.
uint64_t payloadBits(const can_frame& frame);
void setPayloadBits(uint64_t bits, can_frame* frame);
/// Physical value of a signal in `bits`.
double readSignal(uint64_t bits, const SignalSpec& s);
/// Writes a physical value; false (and `bits` unchanged) when it is not finite or outside the
/// signal's physical range.
bool writeSignal(double value, const SignalSpec& s, uint64_t* bits);

enum class DriveState : uint8_t { kDisabled = 0, kEnabled = 1, kFault = 2, kEmergencyStop = 3 };
const char* toString(DriveState s);
enum class DriveRequest : uint8_t { kNone = 0, kEnable = 1, kDisable = 2, kFaultReset = 3 };
enum class NodeState : uint8_t { kStarting = 0, kRunning = 1, kFault = 2, kStopping = 3 };

struct JointCommandMsg {
  int joint = 0;
  double position_rad = 0;
  double velocity_rad_s = 0;  ///< feed-forward
};
struct JointStateMsg {
  int joint = 0;
  DriveState state = DriveState::kDisabled;
  bool holding = false;       ///< watchdog or hold active: the drive is braking to or at rest
  bool limit_active = false;  ///< a limit clamped the motion in the last state period
  double position_rad = 0, velocity_rad_s = 0, torque_nm = 0;
};
struct DriveControlMsg {
  std::array<DriveRequest, kJoints> request{};
};
struct EmergencyStopMsg {
  uint8_t source = 0;  ///< node that sent it (1 master, 2 bridge, 3 operator tool)
  uint8_t reason = 0;  ///< free code, logged
};
/// An operator's explicit release of a latched emergency stop (ngpmpc-robot clear-estop): the
/// drives go from EmergencyStop to Disabled, holding at rest; a FaultReset never does this.
struct ClearEmergencyStopMsg {
  uint8_t source = 3;  ///< node that sent it (3 operator tool)
  uint8_t reason = 0;  ///< free code, logged by the bridge
  uint16_t key = kClearEmergencyStopKey;
};
struct HeartbeatMsg {
  NodeState state = NodeState::kStarting;
  uint32_t uptime_ms = 0;
};
struct DiagnosticsMsg {
  uint32_t crc_errors = 0, sequence_errors = 0, rejected_commands = 0;  ///< saturate at 65535
};

// Encoders: false when a value is not finite or out of its signal's range (nothing written).
// They fill id, dlc, payload, counter and CRC.
bool encode(const JointCommandMsg& m, uint8_t counter, can_frame* f);
bool encode(const JointStateMsg& m, uint8_t counter, can_frame* f);
bool encode(const DriveControlMsg& m, uint8_t counter, can_frame* f);
bool encode(const EmergencyStopMsg& m, uint8_t counter, can_frame* f);
bool encode(const ClearEmergencyStopMsg& m, uint8_t counter, can_frame* f);
bool encode(const HeartbeatMsg& m, bool from_bridge, uint8_t counter, can_frame* f);
bool encode(const DiagnosticsMsg& m, uint8_t counter, can_frame* f);

// Decoders: false when the identifier or length is not the message's. The E2E check is the
// receiver's (E2eChecker); decoding does not judge it.
bool decode(const can_frame& f, JointCommandMsg* m);
bool decode(const can_frame& f, JointStateMsg* m);
bool decode(const can_frame& f, DriveControlMsg* m);
bool decode(const can_frame& f, EmergencyStopMsg* m);
bool decode(const can_frame& f, ClearEmergencyStopMsg* m);
bool decode(const can_frame& f, HeartbeatMsg* m);
bool decode(const can_frame& f, DiagnosticsMsg* m);

/// Worst-case length on the wire of a classical CAN data frame with an 11-bit identifier and
/// `dlc` bytes, bit stuffing included (47 + 8 dlc + floor((34 + 8 dlc - 1) / 4) bits).
int worstCaseFrameBits(int dlc);

}  // namespace ngpmpc::bus
