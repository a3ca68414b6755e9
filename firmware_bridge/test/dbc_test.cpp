// The DBC file and the codec agree: an independent reader of proto/joint_bus.dbc finds every
// message and signal of the codec's table with the same layout and scaling, and packing values
// by the DBC's own description gives the codec's bytes.

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <random>
#include <regex>

#include "ngpmpc/bus/e2e.h"
#include "ngpmpc/bus/joint_bus.h"

namespace ngpmpc::bus {
namespace {

struct DbcSignal {
  int start = 0, length = 0;
  bool intel = true, is_signed = false;
  double factor = 1, offset = 0, minimum = 0, maximum = 0;
  std::string unit;
};
struct DbcMessage {
  std::string name, sender;
  uint32_t id = 0;
  int dlc = 0;
  std::map<std::string, DbcSignal> signals;
};

std::map<uint32_t, DbcMessage> readDbc(const std::string& path) {
  std::ifstream in(path);
  EXPECT_TRUE(in) << path;
  const std::regex bo(R"re(^BO_ (\d+) (\w+): (\d+) (\w+)\s*$)re");
  const std::regex sg(
      R"re(^ SG_ (\w+) : (\d+)\|(\d+)@([01])([+-]) \(([^,]+),([^)]+)\) \[([^|]+)\|([^\]]+)\] "([^"]*)" .*$)re");
  std::map<uint32_t, DbcMessage> out;
  DbcMessage* current = nullptr;
  std::string line;
  while (std::getline(in, line)) {
    std::smatch m;
    if (std::regex_match(line, m, bo)) {
      const uint32_t id = uint32_t(std::stoul(m[1]));
      out[id] = {m[2], m[4], id, std::stoi(m[3]), {}};
      current = &out[id];
    } else if (std::regex_match(line, m, sg)) {
      EXPECT_NE(current, nullptr) << line;
      DbcSignal s;
      s.start = std::stoi(m[2]);
      s.length = std::stoi(m[3]);
      s.intel = m[4] == "1";
      s.is_signed = m[5] == "-";
      s.factor = std::stod(m[6]);
      s.offset = std::stod(m[7]);
      s.minimum = std::stod(m[8]);
      s.maximum = std::stod(m[9]);
      s.unit = m[10];
      current->signals[m[1]] = s;
    } else if (line.empty()) {
      current = nullptr;
    }
  }
  return out;
}

// Packs a physical value by the DBC's description alone (Intel byte order), bit by bit.
void dbcPack(const DbcSignal& s, double value, uint8_t data[8]) {
  const int64_t raw = std::llround((value - s.offset) / s.factor);
  for (int b = 0; b < s.length; ++b) {
    const int pos = s.start + b;
    const bool bit = (uint64_t(raw) >> b) & 1;
    data[pos / 8] = uint8_t((data[pos / 8] & ~(1 << (pos % 8))) | (bit << (pos % 8)));
  }
}

TEST(Dbc, FileAndCodecAgreeOnEveryMessageAndSignal) {
  const auto dbc = readDbc(NGPMPC_DBC);
  ASSERT_EQ(dbc.size(), messageSpecs().size());
  for (const MessageSpec& m : messageSpecs()) {
    SCOPED_TRACE(m.name);
    ASSERT_TRUE(dbc.count(m.id));
    const DbcMessage& d = dbc.at(m.id);
    EXPECT_EQ(d.name, m.name);
    EXPECT_EQ(d.dlc, m.dlc);
    EXPECT_EQ(d.sender, m.sender);
    ASSERT_EQ(d.signals.size(), m.signals.size());
    int bits_used = 0;
    for (const SignalSpec& s : m.signals) {
      SCOPED_TRACE(s.name);
      ASSERT_TRUE(d.signals.count(s.name));
      const DbcSignal& ds = d.signals.at(s.name);
      EXPECT_TRUE(ds.intel);
      EXPECT_EQ(ds.start, s.start_bit);
      EXPECT_EQ(ds.length, s.length);
      EXPECT_EQ(ds.is_signed, s.is_signed);
      EXPECT_DOUBLE_EQ(ds.factor, s.factor);
      EXPECT_DOUBLE_EQ(ds.offset, s.offset);
      EXPECT_DOUBLE_EQ(ds.minimum, s.minimum);
      EXPECT_DOUBLE_EQ(ds.maximum, s.maximum);
      EXPECT_EQ(ds.unit, s.unit);
      EXPECT_LE(s.start_bit + s.length, 8 * m.dlc);
      bits_used += s.length;
    }
    EXPECT_LE(bits_used, 64);
    // The E2E fields sit where e2e.h puts them.
    EXPECT_EQ(d.signals.at("E2E_CRC").start, 0);
    EXPECT_EQ(d.signals.at("E2E_Counter").start, 8);
  }
}

// Other tools must read the same file: numbers in plain decimals (a reader that drops exponent
// forms such as 1e-06 silently loses every Position and Velocity), and a second, independent
// reader (canmatrix, Debian's python3-canmatrix) sees every message and signal of the codec.
TEST(Dbc, NumbersAreWrittenAsPlainDecimals) {
  std::ifstream in(NGPMPC_DBC);
  ASSERT_TRUE(in);
  const std::regex numbers(R"re(^ SG_ .*\(([^,]+),([^)]+)\) \[([^|]+)\|([^\]]+)\].*$)re");
  const std::regex plain(R"re(^-?[0-9]+(\.[0-9]+)?$)re");
  std::string line;
  int signals = 0;
  while (std::getline(in, line)) {
    std::smatch m;
    if (!std::regex_match(line, m, numbers)) continue;
    ++signals;
    for (int k = 1; k <= 4; ++k)
      EXPECT_TRUE(std::regex_match(std::string(m[k]), plain)) << line << ": \"" << m[k] << "\"";
  }
  size_t codec_signals = 0;
  for (const bus::MessageSpec& spec : bus::messageSpecs()) codec_signals += spec.signals.size();
  EXPECT_EQ(size_t(signals), codec_signals);
}

TEST(Dbc, ASecondIndependentReaderSeesTheCodecsLayout) {
  const std::string command =
      std::string("/usr/bin/python3 ") + NGPMPC_DBC_DUMP + " " + NGPMPC_DBC + " 2>/dev/null";
  FILE* pipe = popen(command.c_str(), "r");
  ASSERT_NE(pipe, nullptr);
  std::string text;
  char buf[4096];
  for (size_t n; (n = fread(buf, 1, sizeof buf, pipe)) > 0;) text.append(buf, n);
  ASSERT_EQ(pclose(pipe), 0) << command << " failed (is python3-canmatrix installed? "
                             << "deploy/install-deps.sh installs it)";
  const nlohmann::json dbc = nlohmann::json::parse(text);
  std::map<uint32_t, const nlohmann::json*> by_id;
  for (const nlohmann::json& m : dbc["messages"]) by_id[m["id"].get<uint32_t>()] = &m;
  ASSERT_EQ(by_id.size(), messageSpecs().size());
  for (const MessageSpec& m : messageSpecs()) {
    SCOPED_TRACE(m.name);
    ASSERT_TRUE(by_id.count(m.id));
    const nlohmann::json& d = *by_id.at(m.id);
    EXPECT_EQ(d["name"], m.name);
    EXPECT_EQ(d["dlc"], m.dlc);
    EXPECT_EQ(d["senders"], nlohmann::json::array({m.sender}));
    ASSERT_EQ(d["signals"].size(), m.signals.size());
    for (const SignalSpec& s : m.signals) {
      SCOPED_TRACE(s.name);
      const auto it = std::find_if(d["signals"].begin(), d["signals"].end(),
                                   [&](const nlohmann::json& x) { return x["name"] == s.name; });
      ASSERT_NE(it, d["signals"].end());
      EXPECT_EQ((*it)["start"], s.start_bit);
      EXPECT_EQ((*it)["length"], s.length);
      EXPECT_EQ((*it)["intel"], true);
      EXPECT_EQ((*it)["signed"], s.is_signed);
      EXPECT_DOUBLE_EQ((*it)["factor"].get<double>(), s.factor);
      EXPECT_DOUBLE_EQ((*it)["offset"].get<double>(), s.offset);
      EXPECT_DOUBLE_EQ((*it)["minimum"].get<double>(), s.minimum);
      EXPECT_DOUBLE_EQ((*it)["maximum"].get<double>(), s.maximum);
      EXPECT_EQ((*it)["unit"], s.unit);
    }
  }
}

TEST(Dbc, CodecBytesEqualPackingByTheDbc) {
  const auto dbc = readDbc(NGPMPC_DBC);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(0, 1);
  for (int trial = 0; trial < 200; ++trial) {
    const int j = int(rng() % kJoints);
    const uint8_t counter = uint8_t(rng() % kCounterModulo);
    // Command
    JointCommandMsg c{j, -8 + 16 * u(rng), -5 + 10 * u(rng)};
    can_frame f;
    ASSERT_TRUE(encode(c, counter, &f));
    const DbcMessage& dc = dbc.at(kJointCommandBaseId + j);
    uint8_t expect[8] = {};
    dbcPack(dc.signals.at("Position"), c.position_rad, expect);
    dbcPack(dc.signals.at("Velocity"), c.velocity_rad_s, expect);
    dbcPack(dc.signals.at("E2E_Counter"), counter, expect);
    dbcPack(dc.signals.at("E2E_CRC"), e2eCrc(f.can_id, expect), expect);
    EXPECT_EQ(f.can_id, dc.id);
    EXPECT_EQ(f.len, dc.dlc);
    for (int b = 0; b < 8; ++b) EXPECT_EQ(f.data[b], expect[b]) << "command byte " << b;
    JointCommandMsg back;
    ASSERT_TRUE(decode(f, &back));
    EXPECT_EQ(back.joint, j);
    EXPECT_NEAR(back.position_rad, c.position_rad, 0.5e-6);
    EXPECT_NEAR(back.velocity_rad_s, c.velocity_rad_s, 0.5e-5);
    // State
    JointStateMsg s{j,
                    DriveState(rng() % 4),
                    bool(rng() % 2),
                    bool(rng() % 2),
                    -5 + 10 * u(rng),
                    -3 + 6 * u(rng),
                    -100 + 200 * u(rng)};
    ASSERT_TRUE(encode(s, counter, &f));
    const DbcMessage& ds = dbc.at(kJointStateBaseId + j);
    uint8_t es[8] = {};
    dbcPack(ds.signals.at("DriveState"), double(s.state), es);
    dbcPack(ds.signals.at("Holding"), s.holding, es);
    dbcPack(ds.signals.at("LimitActive"), s.limit_active, es);
    dbcPack(ds.signals.at("Position"), s.position_rad, es);
    dbcPack(ds.signals.at("Velocity"), s.velocity_rad_s, es);
    dbcPack(ds.signals.at("Torque"), s.torque_nm, es);
    dbcPack(ds.signals.at("E2E_Counter"), counter, es);
    dbcPack(ds.signals.at("E2E_CRC"), e2eCrc(f.can_id, es), es);
    for (int b = 0; b < 8; ++b) EXPECT_EQ(f.data[b], es[b]) << "state byte " << b;
    JointStateMsg sb;
    ASSERT_TRUE(decode(f, &sb));
    EXPECT_EQ(sb.state, s.state);
    EXPECT_EQ(sb.holding, s.holding);
    EXPECT_NEAR(sb.position_rad, s.position_rad, 0.5e-5);
    EXPECT_NEAR(sb.torque_nm, s.torque_nm, 0.025);
  }
  // Control and heartbeat frames too.
  DriveControlMsg dcm;
  for (int j = 0; j < kJoints; ++j) dcm.request[j] = DriveRequest(j % 4);
  can_frame f;
  ASSERT_TRUE(encode(dcm, 3, &f));
  uint8_t e[8] = {};
  for (int j = 0; j < kJoints; ++j)
    dbcPack(dbc.at(kDriveControlId).signals.at("Request_" + std::to_string(j + 1)), j % 4, e);
  dbcPack(dbc.at(kDriveControlId).signals.at("E2E_Counter"), 3, e);
  e[0] = e2eCrc(kDriveControlId, e);
  for (int b = 0; b < 8; ++b) EXPECT_EQ(f.data[b], e[b]) << "control byte " << b;
  HeartbeatMsg hb{NodeState::kRunning, 123456789};
  ASSERT_TRUE(encode(hb, /*from_bridge=*/true, 4, &f));
  HeartbeatMsg hb2;
  ASSERT_TRUE(decode(f, &hb2));
  EXPECT_EQ(hb2.uptime_ms, 123456789u);
  EXPECT_EQ(f.can_id, kBridgeHeartbeatId);
}

TEST(Dbc, EncoderRefusesNonFiniteAndOutOfRangeValues) {
  can_frame f;
  std::memset(&f, 0xAB, sizeof(f));
  const can_frame before = f;
  EXPECT_FALSE(encode(JointCommandMsg{0, NAN, 0}, 0, &f));
  EXPECT_FALSE(encode(JointCommandMsg{0, 0, INFINITY}, 0, &f));
  EXPECT_FALSE(encode(JointCommandMsg{0, 9.0, 0}, 0, &f));
  EXPECT_FALSE(encode(JointCommandMsg{0, 0, -6.0}, 0, &f));
  EXPECT_FALSE(encode(JointCommandMsg{7, 0, 0}, 0, &f));
  EXPECT_EQ(std::memcmp(&f, &before, sizeof(f)), 0);
  // A frame of the wrong length or kind does not decode.
  ASSERT_TRUE(encode(JointCommandMsg{2, 0.5, 0.1}, 0, &f));
  JointCommandMsg m;
  can_frame short_frame = f;
  short_frame.len = 7;
  EXPECT_FALSE(decode(short_frame, &m));
  can_frame ext = f;
  ext.can_id |= CAN_EFF_FLAG;
  EXPECT_FALSE(decode(ext, &m));
  JointStateMsg s;
  EXPECT_FALSE(decode(f, &s));
}

TEST(Dbc, WorstCaseFrameLength) {
  EXPECT_EQ(worstCaseFrameBits(8), 135);  // 111 bits + 24 stuff bits
  EXPECT_EQ(worstCaseFrameBits(0), 55);
}

}  // namespace
}  // namespace ngpmpc::bus
