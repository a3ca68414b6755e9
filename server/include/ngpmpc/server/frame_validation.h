#pragma once
// Checks of everything a client sends before the server stores it: scan settings, frame headers,
// encoded images. Free of the gRPC runtime (messages only), so that the fuzz target can link it
// alone. Every rejection carries the gRPC status code it maps to and a message that names the
// field and the limit.

#include <cstdint>
#include <stdexcept>
#include <string>
#include <string_view>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/common/crc32.h"
#include "reconstruction.pb.h"

namespace ngpmpc::server {

namespace pb = ::ngpmpc::reconstruction::v1;

/// The gRPC status codes this service returns (same numbers as grpc::StatusCode).
enum class Code : int {
  kOk = 0,
  kCancelled = 1,
  kInvalidArgument = 3,
  kDeadlineExceeded = 4,
  kNotFound = 5,
  kAlreadyExists = 6,
  kPermissionDenied = 7,
  kResourceExhausted = 8,
  kFailedPrecondition = 9,
  kAborted = 10,
  kInternal = 13,
  kUnavailable = 14,
  kDataLoss = 15,
  kUnauthenticated = 16,
};

/// An error with the status a client should see.
class ServiceError : public std::runtime_error {
 public:
  ServiceError(Code code, const std::string& message) : std::runtime_error(message), code_(code) {}
  Code code() const { return code_; }

 private:
  Code code_;
};

/// What one server accepts. The defaults suit a wrist or handheld scan of a tabletop.
struct FrameLimits {
  uint64_t max_frame_bytes = 16u << 20;  ///< one encoded image
  uint32_t max_frames_per_scan = 4000;   ///< frames in one scan
  uint64_t max_scan_bytes = 8ull << 30;  ///< encoded bytes in one scan
  uint32_t max_image_width = 8192;       ///< pixels
  uint32_t max_image_height = 8192;      ///< pixels
  uint32_t max_frame_index = 999999;     ///< indices run 0..this
  uint32_t max_scans = 1000;             ///< scans the store holds at once
  /// Encoded frame bytes the whole store holds (0: no quota; the free-space floor still holds).
  uint64_t max_store_bytes = 0;
  /// Free space an upload must leave on the data directory's file system, so that the metadata
  /// always has room and DeleteScan can always free space. The floor used is the smaller of this
  /// and a twentieth of the file system (a small disk keeps most of its room for frames).
  uint64_t min_free_bytes = 256ull << 20;
  /// Empty when sane, else the field and the limit.
  std::string validate() const;
};

/// Size and structure of an encoded image, read from its container (PNG chunks, JPEG markers)
/// without decoding it, so that a 20000 x 20000 header is refused before any pixel buffer
/// exists and a truncated file is refused even where the decoder would fill in grey.
struct ImageInfo {
  pb::ImageEncoding encoding = pb::IMAGE_ENCODING_UNSPECIFIED;
  uint32_t width = 0, height = 0;
  int channels = 0;  ///< colour components the container declares
  int bit_depth = 0;
};

/// Reads the container of `bytes` declared as `encoding`; throws ServiceError
/// (INVALID_ARGUMENT) naming what is malformed.
ImageInfo inspectImage(std::string_view bytes, pb::ImageEncoding encoding);

/// Intrinsics of a new scan: throws INVALID_ARGUMENT naming the field (size within the limits,
/// positive focal lengths, principal point inside the image, 0, 4 or 5 distortion terms).
CameraIntrinsics checkIntrinsics(const pb::CameraIntrinsics& k, const FrameLimits& limits);
/// A whole CreateScan request (intrinsics, a non-empty finite workspace, text lengths).
void checkCreateScan(const pb::CreateScanRequest& request, const FrameLimits& limits);

/// A frame header on its own: index, encoding, a finite rigid pose, declared size.
void checkFrameHeader(const pb::FrameHeader& header, const FrameLimits& limits);

/// The full check of one frame before it is stored: the header, the container against the
/// declared encoding and the scan's image size, then a real decode (8-bit, 1, 3 or 4 channels).
/// `bytes` must be exactly header.size_bytes long.
void checkFrame(const pb::FrameHeader& header, std::string_view bytes,
                const CameraIntrinsics& scan_intrinsics, const FrameLimits& limits);

/// zlib CRC-32 of a byte range (shared with the client).
using ::ngpmpc::crc32Of;

/// Server-generated identifiers: "scan-" or "job-" and 16 lowercase hex digits. A client string
/// is looked up only once it has this exact form (it never becomes a path otherwise).
std::string newId(std::string_view prefix);
bool isWellFormedId(std::string_view id, std::string_view prefix);

}  // namespace ngpmpc::server
