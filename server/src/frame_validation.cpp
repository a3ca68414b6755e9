#include "ngpmpc/server/frame_validation.h"

#include <zlib.h>

#include <Eigen/Core>
#include <cmath>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <random>

namespace ngpmpc::server {
namespace {

[[noreturn]] void invalid(const std::string& message) {
  throw ServiceError(Code::kInvalidArgument, message);
}

uint32_t be32(const unsigned char* p) {
  return uint32_t(p[0]) << 24 | uint32_t(p[1]) << 16 | uint32_t(p[2]) << 8 | uint32_t(p[3]);
}
uint32_t be16(const unsigned char* p) { return uint32_t(p[0]) << 8 | uint32_t(p[1]); }

// PNG (ISO/IEC 15948): signature, IHDR first, every chunk's CRC, IEND last and at the end.
ImageInfo inspectPng(std::string_view bytes) {
  static constexpr unsigned char kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  const auto* p = reinterpret_cast<const unsigned char*>(bytes.data());
  const size_t n = bytes.size();
  if (n < 8 || std::memcmp(p, kSignature, 8) != 0) invalid("image: not a PNG (bad signature)");
  ImageInfo info;
  info.encoding = pb::PNG;
  size_t at = 8;
  bool seen_ihdr = false, seen_idat = false;
  while (true) {
    if (n - at < 12)
      invalid("image: PNG truncated at byte " + std::to_string(at) + " of " + std::to_string(n) +
              " (no IEND chunk)");
    const uint32_t length = be32(p + at);
    if (length > n - at - 12)
      invalid("image: PNG truncated: chunk at byte " + std::to_string(at) + " declares " +
              std::to_string(length) + " bytes, " + std::to_string(n - at - 12) + " remain");
    const std::string_view type(bytes.data() + at + 4, 4);
    const uint32_t crc = be32(p + at + 8 + length);
    if (uint32_t(::crc32(::crc32(0L, Z_NULL, 0), p + at + 4, 4 + length)) != crc)
      invalid("image: PNG chunk '" + std::string(type) + "' at byte " + std::to_string(at) +
              " fails its CRC (corrupt or truncated)");
    if (!seen_ihdr) {
      if (type != "IHDR" || length != 13) invalid("image: PNG does not start with an IHDR chunk");
      seen_ihdr = true;
      info.width = be32(p + at + 8);
      info.height = be32(p + at + 12);
      info.bit_depth = p[at + 16];
      const int colour_type = p[at + 17];
      info.channels = colour_type == 2 ? 3 : colour_type == 3 ? 3 : colour_type == 6 ? 4 : 0;
      if (info.channels == 0)
        invalid("image: PNG colour type " + std::to_string(colour_type) +
                " is not RGB, RGBA or palette (colour images only)");
    } else if (type == "IDAT") {
      seen_idat = true;
    } else if (type == "IEND") {
      if (at + 12 != n)
        invalid("image: " + std::to_string(n - at - 12) + " bytes after the PNG IEND chunk");
      if (!seen_idat) invalid("image: PNG has no image data (IDAT)");
      return info;
    }
    at += 12 + length;
  }
}

bool isStartOfFrame(unsigned char m) {
  return m >= 0xc0 && m <= 0xcf && m != 0xc4 && m != 0xc8 && m != 0xcc;
}

// JPEG (ITU-T T.81): SOI, marker segments, entropy-coded scans, EOI as the last two bytes.
ImageInfo inspectJpeg(std::string_view bytes) {
  const auto* p = reinterpret_cast<const unsigned char*>(bytes.data());
  const size_t n = bytes.size();
  if (n < 4 || p[0] != 0xff || p[1] != 0xd8) invalid("image: not a JPEG (no SOI marker)");
  ImageInfo info;
  info.encoding = pb::JPEG;
  bool seen_frame = false, seen_scan = false;
  size_t at = 2;
  while (true) {
    if (at + 2 > n)
      invalid("image: JPEG truncated at byte " + std::to_string(at) + " of " + std::to_string(n) +
              " (no EOI marker)");
    if (p[at] != 0xff)
      invalid("image: JPEG has no marker at byte " + std::to_string(at) + " (corrupt)");
    const unsigned char m = p[at + 1];
    if (m == 0xff) {  // fill byte
      ++at;
      continue;
    }
    if (m == 0xd9) {
      if (!seen_frame || !seen_scan) invalid("image: JPEG ends before a frame and a scan");
      if (at + 2 != n)
        invalid("image: " + std::to_string(n - at - 2) + " bytes after the JPEG EOI marker");
      return info;
    }
    if (m == 0x01 || (m >= 0xd0 && m <= 0xd7)) {  // markers without a length
      at += 2;
      continue;
    }
    if (at + 4 > n) invalid("image: JPEG truncated in the marker at byte " + std::to_string(at));
    const uint32_t length = be16(p + at + 2);
    if (length < 2 || at + 2 + length > n)
      invalid("image: JPEG truncated: segment at byte " + std::to_string(at) + " declares " +
              std::to_string(length) + " bytes");
    if (isStartOfFrame(m)) {
      if (length < 8) invalid("image: JPEG frame header too short");
      info.bit_depth = p[at + 4];
      info.height = be16(p + at + 5);
      info.width = be16(p + at + 7);
      info.channels = p[at + 9];
      seen_frame = true;
    }
    at += 2 + length;
    if (m == 0xda) {  // start of scan: entropy-coded data up to the next real marker
      if (!seen_frame) invalid("image: JPEG scan before its frame header");
      seen_scan = true;
      while (at + 1 < n &&
             !(p[at] == 0xff && p[at + 1] != 0x00 && !(p[at + 1] >= 0xd0 && p[at + 1] <= 0xd7)))
        ++at;
      if (at + 1 >= n)
        invalid("image: JPEG truncated inside its entropy-coded data (no EOI marker)");
    }
  }
}

bool finite(double v) { return std::isfinite(v); }

}  // namespace

std::string FrameLimits::validate() const {
  if (max_frame_bytes < 64) return "max_frame_bytes must be >= 64";
  if (max_frames_per_scan < 1) return "max_frames_per_scan must be >= 1";
  if (max_scan_bytes < max_frame_bytes) return "max_scan_bytes must be >= max_frame_bytes";
  if (max_image_width < 8 || max_image_width > 65535)
    return "max_image_width must be in [8, 65535]";
  if (max_image_height < 8 || max_image_height > 65535)
    return "max_image_height must be in [8, 65535]";
  if (max_scans < 1) return "max_scans must be >= 1";
  if (max_store_bytes != 0 && max_store_bytes < max_frame_bytes)
    return "max_store_bytes must be 0 (no quota) or >= max_frame_bytes";
  return "";
}

ImageInfo inspectImage(std::string_view bytes, pb::ImageEncoding encoding) {
  switch (encoding) {
    case pb::PNG:
      return inspectPng(bytes);
    case pb::JPEG:
      return inspectJpeg(bytes);
    default:
      invalid("encoding: must be JPEG or PNG");
  }
}

CameraIntrinsics checkIntrinsics(const pb::CameraIntrinsics& k, const FrameLimits& limits) {
  if (k.width() < 8 || k.width() > limits.max_image_width)
    invalid("intrinsics.width: " + std::to_string(k.width()) + " not in [8, " +
            std::to_string(limits.max_image_width) + "]");
  if (k.height() < 8 || k.height() > limits.max_image_height)
    invalid("intrinsics.height: " + std::to_string(k.height()) + " not in [8, " +
            std::to_string(limits.max_image_height) + "]");
  const double w = k.width(), h = k.height();
  auto focal = [&](const char* name, double f) {
    if (!finite(f) || f < 0.05 * w || f > 100 * w)
      invalid(std::string("intrinsics.") + name + ": " + std::to_string(f) +
              " px not in [0.05, 100] x width");
  };
  focal("fx", k.fx());
  focal("fy", k.fy());
  if (!finite(k.cx()) || k.cx() < 0 || k.cx() > w)
    invalid("intrinsics.cx: " + std::to_string(k.cx()) + " not in [0, width]");
  if (!finite(k.cy()) || k.cy() < 0 || k.cy() > h)
    invalid("intrinsics.cy: " + std::to_string(k.cy()) + " not in [0, height]");
  const int nd = k.distortion_size();
  if (nd != 0 && nd != 4 && nd != 5)
    invalid("intrinsics.distortion: " + std::to_string(nd) +
            " values; expected 0, 4 (k1 k2 p1 p2) or 5 (k1 k2 p1 p2 k3)");
  for (int i = 0; i < nd; ++i)
    if (!finite(k.distortion(i)) || std::abs(k.distortion(i)) > 10)
      invalid("intrinsics.distortion[" + std::to_string(i) + "]: must be finite, |value| <= 10");
  CameraIntrinsics c;
  c.width = int(k.width());
  c.height = int(k.height());
  c.fx = k.fx();
  c.fy = k.fy();
  c.cx = k.cx();
  c.cy = k.cy();
  if (nd >= 4) {
    c.k1 = k.distortion(0);
    c.k2 = k.distortion(1);
    c.p1 = k.distortion(2);
    c.p2 = k.distortion(3);
  }
  if (nd == 5) c.k3 = k.distortion(4);
  if (const std::string e = c.validate(); !e.empty()) invalid("intrinsics: " + e);
  return c;
}

void checkCreateScan(const pb::CreateScanRequest& r, const FrameLimits& limits) {
  if (!r.has_intrinsics()) invalid("intrinsics: required");
  checkIntrinsics(r.intrinsics(), limits);
  if (!r.has_workspace()) invalid("workspace: required");
  const pb::Vec3 lo = r.workspace().min(), hi = r.workspace().max();
  const double a[3] = {lo.x(), lo.y(), lo.z()}, b[3] = {hi.x(), hi.y(), hi.z()};
  for (int i = 0; i < 3; ++i) {
    const char axis = char('x' + i);
    if (!finite(a[i]) || !finite(b[i]) || std::abs(a[i]) > 100 || std::abs(b[i]) > 100)
      invalid(std::string("workspace.") + axis + ": must be finite, within 100 m of the origin");
    if (!(b[i] > a[i])) invalid(std::string("workspace.max.") + axis + ": must exceed min");
  }
  if (r.frame_id().size() > 64) invalid("frame_id: longer than 64 bytes");
  for (const char ch : r.frame_id())
    if (ch < 0x21 || ch > 0x7e) invalid("frame_id: printable ASCII without spaces only");
  if (r.label().size() > 256) invalid("label: longer than 256 bytes");
  if (r.expected_frames() > limits.max_frames_per_scan)
    throw ServiceError(Code::kResourceExhausted,
                       "expected_frames: " + std::to_string(r.expected_frames()) +
                           " exceeds the limit of " + std::to_string(limits.max_frames_per_scan) +
                           " frames per scan");
}

void checkFrameHeader(const pb::FrameHeader& h, const FrameLimits& limits) {
  if (h.frame_index() > limits.max_frame_index)
    invalid("frame_index: " + std::to_string(h.frame_index()) + " exceeds " +
            std::to_string(limits.max_frame_index));
  if (h.encoding() != pb::JPEG && h.encoding() != pb::PNG) invalid("encoding: must be JPEG or PNG");
  if (h.size_bytes() == 0) invalid("size_bytes: must be > 0");
  if (h.size_bytes() > limits.max_frame_bytes)
    throw ServiceError(Code::kResourceExhausted,
                       "size_bytes: " + std::to_string(h.size_bytes()) + " exceeds the limit of " +
                           std::to_string(limits.max_frame_bytes) + " bytes per frame");
  if (h.camera_to_base_size() != 16)
    invalid("camera_to_base: " + std::to_string(h.camera_to_base_size()) +
            " values; expected 16 (4 x 4 row-major)");
  Eigen::Matrix4d T;
  for (int i = 0; i < 16; ++i) {
    const double v = h.camera_to_base(i);
    if (!finite(v))
      invalid("camera_to_base[" + std::to_string(i) + "]: not finite (" + std::to_string(v) + ")");
    T(i / 4, i % 4) = v;
  }
  if ((T.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).cwiseAbs().maxCoeff() > 1e-9)
    invalid("camera_to_base: last row must be 0 0 0 1");
  const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
  const double orthogonality =
      (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (orthogonality > 1e-6)
    invalid("camera_to_base: rotation not orthonormal (|R^T R - I| = " +
            std::to_string(orthogonality) + ", limit 1e-6)");
  if (R.determinant() < 0) invalid("camera_to_base: rotation is a reflection (det < 0)");
  if (T.topRightCorner<3, 1>().cwiseAbs().maxCoeff() > 100)
    invalid("camera_to_base: translation more than 100 m from the origin");
}

void checkFrame(const pb::FrameHeader& h, std::string_view bytes, const CameraIntrinsics& k,
                const FrameLimits& limits) {
  checkFrameHeader(h, limits);
  if (bytes.size() != h.size_bytes())
    invalid("data: " + std::to_string(bytes.size()) + " bytes received, size_bytes declared " +
            std::to_string(h.size_bytes()));
  const ImageInfo info = inspectImage(bytes, h.encoding());
  if (info.width > limits.max_image_width || info.height > limits.max_image_height)
    throw ServiceError(Code::kResourceExhausted,
                       "image: " + std::to_string(info.width) + " x " +
                           std::to_string(info.height) + " exceeds the limit of " +
                           std::to_string(limits.max_image_width) + " x " +
                           std::to_string(limits.max_image_height));
  if (info.width == 0 || info.height == 0)
    invalid("image: " + std::to_string(info.width) + " x " + std::to_string(info.height) +
            " has no pixels");
  if (int(info.width) != k.width || int(info.height) != k.height)
    invalid("image: " + std::to_string(info.width) + " x " + std::to_string(info.height) +
            " differs from the scan's intrinsics " + std::to_string(k.width) + " x " +
            std::to_string(k.height));
  if (info.bit_depth != 8)
    invalid("image: " + std::to_string(info.bit_depth) + "-bit samples; 8-bit only");
  if (info.channels != 3 && info.channels != 4)
    invalid("image: " + std::to_string(info.channels) + " colour components; colour only");
  const cv::Mat encoded(1, int(bytes.size()), CV_8UC1,
                        const_cast<char*>(bytes.data()));  // imdecode only reads it
  const cv::Mat decoded = cv::imdecode(encoded, cv::IMREAD_COLOR);
  if (decoded.empty()) invalid("image: does not decode");
  if (decoded.cols != k.width || decoded.rows != k.height)
    invalid("image: decodes to " + std::to_string(decoded.cols) + " x " +
            std::to_string(decoded.rows) + ", not the declared size");
}

std::string newId(std::string_view prefix) {
  static thread_local std::mt19937_64 rng([] {
    std::random_device device;
    return (uint64_t(device()) << 32) ^ device();
  }());
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(rng()));
  return std::string(prefix) + "-" + hex;
}

bool isWellFormedId(std::string_view id, std::string_view prefix) {
  if (id.size() != prefix.size() + 17 || id.substr(0, prefix.size()) != prefix ||
      id[prefix.size()] != '-')
    return false;
  for (const char c : id.substr(prefix.size() + 1))
    if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) return false;
  return true;
}

}  // namespace ngpmpc::server
