#include "ngpmpc/common/image_header.h"

#include <array>
#include <fstream>

namespace ngpmpc {
namespace {

std::optional<ImageSize> jpegSize(std::ifstream& in) {
  const auto byte = [&in]() -> int {
    const int c = in.get();
    return c == std::char_traits<char>::eof() ? -1 : c;
  };
  while (in) {
    int marker = byte();
    if (marker != 0xFF) return std::nullopt;
    while (marker == 0xFF) marker = byte();                                   // fill bytes
    if (marker < 0 || marker == 0xD9 || marker == 0xDA) return std::nullopt;  // EOI, SOS
    if (marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) continue;       // no length
    const int hi = byte(), lo = byte();
    if (hi < 0 || lo < 0) return std::nullopt;
    const int length = (hi << 8) | lo;
    if (length < 2) return std::nullopt;
    const bool sof =
        marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (sof) {
      byte();  // precision
      const int h1 = byte(), h0 = byte(), w1 = byte(), w0 = byte();
      if (w0 < 0) return std::nullopt;
      return ImageSize{(w1 << 8) | w0, (h1 << 8) | h0};
    }
    in.seekg(length - 2, std::ios::cur);
  }
  return std::nullopt;
}

}  // namespace

std::optional<ImageSize> imageFileSize(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::array<unsigned char, 24> head{};
  in.read(reinterpret_cast<char*>(head.data()), 2);
  if (in.gcount() != 2) return std::nullopt;
  if (head[0] == 0xFF && head[1] == 0xD8) return jpegSize(in);
  // PNG: the 8-byte signature, then the IHDR chunk (length, "IHDR", width, height big-endian).
  in.read(reinterpret_cast<char*>(head.data()) + 2, 22);
  static constexpr unsigned char kPng[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  if (in.gcount() != 22 || !std::equal(kPng, kPng + 8, head.begin()) || head[12] != 'I' ||
      head[13] != 'H' || head[14] != 'D' || head[15] != 'R')
    return std::nullopt;
  const auto be32 = [&](int at) {
    return (uint32_t(head[at]) << 24) | (uint32_t(head[at + 1]) << 16) |
           (uint32_t(head[at + 2]) << 8) | uint32_t(head[at + 3]);
  };
  const uint32_t w = be32(16), h = be32(20);
  if (w == 0 || h == 0 || w > (1u << 30) || h > (1u << 30)) return std::nullopt;
  return ImageSize{int(w), int(h)};
}

}  // namespace ngpmpc
