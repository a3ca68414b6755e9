// Writes the seed corpus of frame_fuzzer (tests/fuzz/corpus): valid 32 x 24 PNG and JPEG frames
// with a rigid pose, and the bad cases of the service's table (truncated, 0 x 0, a huge header,
// a NaN pose, a non-rigid rotation). Run once; the files are committed.
//   make_seeds OUT_DIR

#include <zlib.h>

#include <cmath>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "reconstruction.pb.h"

namespace pb = ::ngpmpc::reconstruction::v1;

namespace {

std::string header(double pose00, double pose03) {
  pb::FrameHeader h;
  h.set_scan_id("scan-0123456789abcdef");
  h.set_frame_index(7);
  const double pose[16] = {pose00, 0, 0, pose03, 0, 1, 0, 0.2, 0, 0, 1, 0.5, 0, 0, 0, 1};
  for (double v : pose) h.add_camera_to_base(v);
  h.set_timestamp_ns(123456789);
  return h.SerializeAsString();
}

void write(const std::string& dir, const std::string& name, bool jpeg, const std::string& h,
           const std::string& image) {
  std::string bytes(1, char(jpeg ? 1 : 0));
  bytes.push_back(char(h.size() & 0xff));
  bytes.push_back(char(h.size() >> 8));
  std::ofstream(dir + "/" + name, std::ios::binary) << bytes << h << image;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) return 2;
  const std::string dir = argv[1];
  cv::Mat img(24, 32, CV_8UC3);
  for (int y = 0; y < 24; ++y)
    for (int x = 0; x < 32; ++x) img.at<cv::Vec3b>(y, x) = cv::Vec3b(x * 8, y * 10, 128);
  std::vector<uchar> png, jpg;
  cv::imencode(".png", img, png);
  cv::imencode(".jpg", img, jpg);
  const std::string p(png.begin(), png.end()), j(jpg.begin(), jpg.end());
  const std::string good = header(1, 0.1);
  write(dir, "valid_png", false, good, p);
  write(dir, "valid_jpeg", true, good, j);
  write(dir, "truncated_jpeg", true, good, j.substr(0, j.size() / 2));
  write(dir, "truncated_png", false, good, p.substr(0, p.size() - 7));
  write(dir, "nan_pose", false, header(1, std::nan("")), p);
  write(dir, "non_rigid", true, header(1.2, 0.1), j);
  std::string huge = p;  // IHDR width and height (bytes 16..23) set to 20000, CRC made right
  huge[16] = huge[20] = 0;
  huge[17] = huge[21] = 0;
  huge[18] = huge[22] = char(0x4e);
  huge[19] = huge[23] = char(0x20);
  const uint32_t crc = uint32_t(::crc32(0L, reinterpret_cast<const Bytef*>(huge.data() + 12), 17));
  for (int i = 0; i < 4; ++i) huge[29 + i] = char((crc >> (24 - 8 * i)) & 0xff);
  write(dir, "huge_header", false, good, huge);
  write(dir, "empty_image", false, good, "");
  return 0;
}
