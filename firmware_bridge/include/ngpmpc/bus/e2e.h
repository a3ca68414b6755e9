#pragma once
// End-to-end protection of every joint-bus frame, in the manner of AUTOSAR E2E Profile 11:
// byte 0 holds a CRC-8 SAE J1850 (polynomial 0x1D, initial value 0xFF, final XOR 0xFF) over the
// frame's data ID (its 11-bit CAN identifier, low byte then high byte) and data bytes 1..7; the
// low nibble of byte 1 holds an alive counter that runs 0..14 and wraps (15 is never sent).
// Written here because no library of the project's list implements the profile.

#include <cstddef>
#include <cstdint>

namespace ngpmpc::bus {

/// CRC-8 SAE J1850 of `n` bytes, continuing from `crc` (pass 0xFF to start; XOR 0xFF at the end).
uint8_t crc8J1850Update(uint8_t crc, const uint8_t* data, size_t n);
/// The whole CRC-8 SAE J1850 of `n` bytes (initial 0xFF, final XOR 0xFF). Check value of
/// "123456789" is 0x4B.
uint8_t crc8J1850(const uint8_t* data, size_t n);

constexpr uint8_t kCounterModulo = 15;  ///< counter values 0..14

/// The protection CRC of an 8-byte frame payload for data ID `can_id` (byte 0 is not covered).
uint8_t e2eCrc(uint32_t can_id, const uint8_t data[8]);
/// Writes counter (mod 15) into byte 1's low nibble, then the CRC into byte 0.
void e2eProtect(uint32_t can_id, uint8_t counter, uint8_t data[8]);

enum class E2eStatus {
  kOk,             ///< CRC right, counter one ahead (or the first frame seen)
  kOkSomeLost,     ///< CRC right, a few frames lost in between (within the allowed gap)
  kRepeated,       ///< CRC right, the same counter again: a duplicate, ignore
  kWrongSequence,  ///< CRC right, counter jumped further than allowed
  kBadCrc,         ///< the frame is corrupt
};
const char* toString(E2eStatus status);

/// The receiver's state for one data ID: checks CRC and counter continuity.
class E2eChecker {
 public:
  /// `max_delta`: the largest counter step still accepted (frames lost in between).
  E2eChecker() = default;
  explicit E2eChecker(uint8_t max_delta) : max_delta_(max_delta) {}
  E2eStatus check(uint32_t can_id, const uint8_t data[8]);
  /// Forget the last counter (after a timeout the next frame counts as the first).
  void reset() { has_last_ = false; }

 private:
  uint8_t max_delta_ = 3;
  uint8_t last_ = 0;
  bool has_last_ = false;
};

}  // namespace ngpmpc::bus
