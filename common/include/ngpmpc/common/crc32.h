#pragma once
// zlib's CRC-32 over a byte range of any length (zlib takes uInt lengths): the checksum of
// frames and results on the reconstruction service's wire.

#include <zlib.h>

#include <algorithm>
#include <cstdint>
#include <string_view>

namespace ngpmpc {

inline uint32_t crc32Of(std::string_view bytes) {
  uLong crc = ::crc32(0L, Z_NULL, 0);
  for (size_t at = 0; at < bytes.size();) {
    const uInt n = uInt(std::min<size_t>(bytes.size() - at, size_t(1) << 30));
    crc = ::crc32(crc, reinterpret_cast<const Bytef*>(bytes.data() + at), n);
    at += n;
  }
  return uint32_t(crc);
}

}  // namespace ngpmpc
