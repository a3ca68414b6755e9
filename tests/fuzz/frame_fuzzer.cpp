// libFuzzer target for the frame validation path: everything a client can put in one uploaded
// frame (the serialised FrameHeader and the encoded bytes) goes through the checks the server
// runs before it stores anything. A ServiceError is the expected outcome for bad input; any
// other exception, a crash or a sanitizer report is a bug.
//
// Input layout: byte 0 picks the declared encoding (even: PNG, odd: JPEG), bytes 1-2 are the
// little-endian length of a serialised FrameHeader that follows, the rest is the image.

#include <cstddef>
#include <cstdint>
#include <string_view>

#include "ngpmpc/server/frame_validation.h"

namespace pb = ngpmpc::server::pb;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 3) return 0;
  const pb::ImageEncoding encoding = (data[0] & 1) ? pb::JPEG : pb::PNG;
  const size_t header_size = std::min<size_t>(size - 3, size_t(data[1]) | size_t(data[2]) << 8);
  pb::FrameHeader header;
  if (!header.ParseFromArray(data + 3, int(header_size))) header.Clear();
  const std::string_view image(reinterpret_cast<const char*>(data + 3 + header_size),
                               size - 3 - header_size);
  header.set_encoding(encoding);
  header.set_size_bytes(image.size());

  ngpmpc::server::FrameLimits limits;
  limits.max_frame_bytes = 1 << 20;
  limits.max_scan_bytes = 1 << 20;
  limits.max_image_width = 512;
  limits.max_image_height = 512;
  ngpmpc::CameraIntrinsics camera;
  camera.width = 32;
  camera.height = 24;
  camera.fx = camera.fy = 30;
  camera.cx = 16;
  camera.cy = 12;
  try {
    ngpmpc::server::inspectImage(image, encoding);
  } catch (const ngpmpc::server::ServiceError&) {
  }
  try {
    ngpmpc::server::checkFrameHeader(header, limits);
  } catch (const ngpmpc::server::ServiceError&) {
  }
  try {
    ngpmpc::server::checkFrame(header, image, camera, limits);
  } catch (const ngpmpc::server::ServiceError&) {
  }
  return 0;
}
