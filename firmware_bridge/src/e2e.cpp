#include "ngpmpc/bus/e2e.h"

namespace ngpmpc::bus {

uint8_t crc8J1850Update(uint8_t crc, const uint8_t* data, size_t n) {
  for (size_t i = 0; i < n; ++i) {
    crc ^= data[i];
    for (int b = 0; b < 8; ++b) crc = (crc & 0x80) ? uint8_t((crc << 1) ^ 0x1D) : uint8_t(crc << 1);
  }
  return crc;
}

uint8_t crc8J1850(const uint8_t* data, size_t n) { return crc8J1850Update(0xFF, data, n) ^ 0xFF; }

uint8_t e2eCrc(uint32_t can_id, const uint8_t data[8]) {
  const uint8_t id[2] = {uint8_t(can_id & 0xFF), uint8_t((can_id >> 8) & 0xFF)};
  uint8_t crc = crc8J1850Update(0xFF, id, 2);
  crc = crc8J1850Update(crc, data + 1, 7);
  return crc ^ 0xFF;
}

void e2eProtect(uint32_t can_id, uint8_t counter, uint8_t data[8]) {
  data[1] = uint8_t((data[1] & 0xF0) | (counter % kCounterModulo));
  data[0] = e2eCrc(can_id, data);
}

const char* toString(E2eStatus s) {
  switch (s) {
    case E2eStatus::kOk:
      return "ok";
    case E2eStatus::kOkSomeLost:
      return "ok, some lost";
    case E2eStatus::kRepeated:
      return "repeated";
    case E2eStatus::kWrongSequence:
      return "wrong sequence";
    case E2eStatus::kBadCrc:
      return "bad CRC";
  }
  return "?";
}

E2eStatus E2eChecker::check(uint32_t can_id, const uint8_t data[8]) {
  if (e2eCrc(can_id, data) != data[0]) return E2eStatus::kBadCrc;
  const uint8_t counter = data[1] & 0x0F;
  if (counter >= kCounterModulo) return E2eStatus::kBadCrc;  // 15 is never sent
  if (!has_last_) {
    has_last_ = true;
    last_ = counter;
    return E2eStatus::kOk;
  }
  const uint8_t delta = uint8_t((counter + kCounterModulo - last_) % kCounterModulo);
  if (delta == 0) return E2eStatus::kRepeated;
  if (delta > max_delta_) {
    last_ = counter;  // resynchronise on the new sequence
    return E2eStatus::kWrongSequence;
  }
  last_ = counter;
  return delta == 1 ? E2eStatus::kOk : E2eStatus::kOkSomeLost;
}

}  // namespace ngpmpc::bus
