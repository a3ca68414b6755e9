// The host side of the power-cut test (tests/kernel/run_power_cut.sh): talks to ngpmpc-server in
// the QEMU guest and checks the guest's disk image after QEMU was killed.
//
//   power_cut_client upload --target HOST:PORT --state DIR
//       Waits for the server, checks that every frame recorded as acknowledged in DIR/acked.log
//       is stored with its CRC (GetScan after the guest booted again from the cut disk), then
//       uploads deterministic noise frames until it is killed, appending "index crc32" to
//       acked.log (synced) for every acknowledgement.
//   power_cut_client check-image --image DISK --state DIR
//       With QEMU dead: replays the ext4 journal on a copy of the image (e2fsck -E
//       journal_only, what the next mount does), reads every acknowledged frame's file out of it
//       (debugfs) and compares its CRC with the acknowledgement.
//
// Each mode appends one line to DIR/results.log: "db|image acked=N lost=M" and exits 0, or 1
// when a check found a lost frame, or 2 on a usage or connection error.

#include <fcntl.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>

#include "ngpmpc/common/crc32.h"
#include "ngpmpc/robot/reconstruction_client.h"

namespace {

namespace fs = std::filesystem;
using ngpmpc::robot::ClientOptions;
using ngpmpc::robot::ReconstructionClient;
using ngpmpc::robot::UploadFrame;

constexpr int kWidth = 160, kHeight = 120;

// Frame `index`: incompressible noise (each PNG about 57 KB), the same bytes on every run.
UploadFrame frameOf(uint32_t index) {
  cv::Mat image(kHeight, kWidth, CV_8UC3);
  cv::RNG rng(0x9e3779b9u + index);
  rng.fill(image, cv::RNG::UNIFORM, 0, 256);
  std::vector<uchar> png;
  cv::imencode(".png", image, png);
  UploadFrame f;
  f.index = index;
  f.bytes.assign(png.begin(), png.end());
  f.T_base_camera.translation() = Eigen::Vector3d(0.5, 0, 0.4);
  return f;
}

std::map<uint32_t, uint32_t> readAcked(const fs::path& state) {
  std::map<uint32_t, uint32_t> acked;
  std::ifstream in(state / "acked.log");
  uint32_t index = 0, crc = 0;
  while (in >> index >> crc) acked[index] = crc;
  return acked;
}

void appendSynced(const fs::path& path, const std::string& line) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0) throw std::runtime_error("cannot open " + path.string());
  const bool ok = ::write(fd, line.data(), line.size()) == ssize_t(line.size()) && ::fsync(fd) == 0;
  ::close(fd);
  if (!ok) throw std::runtime_error("cannot write " + path.string());
}

std::string readText(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

int report(const fs::path& state, const std::string& what, size_t acked, size_t lost,
           const std::string& detail) {
  const std::string line = what + " acked=" + std::to_string(acked) +
                           " lost=" + std::to_string(lost) + (detail.empty() ? "" : " " + detail);
  appendSynced(state / "results.log", line + "\n");
  std::printf("power-cut: %s\n", line.c_str());
  return lost == 0 ? 0 : 1;
}

int upload(const std::string& target, const fs::path& state) {
  ClientOptions o;
  o.target = target;
  o.call_timeout_s = 600;
  ReconstructionClient client(o);
  client.waitUntilServing(180);
  std::string scan_id = readText(state / "scan_id");
  if (scan_id.empty()) {
    ngpmpc::CameraIntrinsics k;
    k.width = kWidth;
    k.height = kHeight;
    k.fx = k.fy = 150;
    k.cx = kWidth / 2.0;
    k.cy = kHeight / 2.0;
    scan_id = client
                  .createScan(k, Eigen::AlignedBox3d(Eigen::Vector3d(0.4, -0.1, 0),
                                                     Eigen::Vector3d(0.6, 0.1, 0.1)))
                  .scan_id();
    appendSynced(state / "scan_id", scan_id);
  }
  // What the last cut left in the metadata: every acknowledged frame must be stored.
  const std::map<uint32_t, uint32_t> acked = readAcked(state);
  std::map<uint32_t, uint32_t> stored;
  const ngpmpc::reconstruction::v1::Scan scan = client.getScan(scan_id);
  for (const auto& f : scan.frames()) stored[f.frame_index()] = f.crc32();
  size_t lost = 0;
  std::string first_lost;
  for (const auto& [index, crc] : acked) {
    const auto it = stored.find(index);
    if (it != stored.end() && it->second == crc) continue;
    if (lost++ == 0) first_lost = "first=" + std::to_string(index);
  }
  const int rc = report(state, "db", acked.size(), lost, first_lost);
  uint32_t next = 0;
  while (stored.count(next)) ++next;
  for (;;) {  // until the harness kills this process together with the guest
    std::vector<UploadFrame> batch;
    for (uint32_t i = next; i < next + 8; ++i) batch.push_back(frameOf(i));
    client.upload(scan_id, batch, [&](const ngpmpc::reconstruction::v1::FrameAck& ack) {
      appendSynced(state / "acked.log",
                   std::to_string(ack.frame_index()) + " " + std::to_string(ack.crc32()) + "\n");
    });
    next += 8;
    if (rc != 0) return rc;  // a loss is the result; no need to go on
  }
}

int checkImage(const fs::path& image, const fs::path& state) {
  const std::string scan_id = readText(state / "scan_id");
  const std::map<uint32_t, uint32_t> acked = readAcked(state);
  if (scan_id.empty() || acked.empty()) return report(state, "image", 0, 0, "");
  const fs::path out = state / "dump";
  fs::remove_all(out);
  fs::create_directories(out);
  const fs::path commands = state / "debugfs.cmd";
  {
    std::ofstream cmd(commands);
    for (const auto& [index, crc] : acked) {
      char name[32];
      std::snprintf(name, sizeof name, "%06u.png", index);
      cmd << "dump /store/scans/" << scan_id << "/frames/" << name << " " << (out / name).string()
          << "\n";
    }
  }
  // A copy of the disk with its journal replayed, as the kernel replays it at the next mount
  // (debugfs alone reads the file system as it was before the journal's last transactions).
  const fs::path copy = state / "check.img";
  const std::string replay = "cp --sparse=always " + image.string() + " " + copy.string() +
                             " && e2fsck -E journal_only -y " + copy.string() + " > " +
                             (state / "e2fsck.log").string() + " 2>&1";
  if (std::system(replay.c_str()) != 0 && !fs::exists(copy))
    throw std::runtime_error("cannot copy the disk image: " + replay);
  const std::string run = "debugfs -f " + commands.string() + " " + copy.string() + " > " +
                          (state / "debugfs.log").string() + " 2>&1";
  if (std::system(run.c_str()) != 0) throw std::runtime_error("debugfs failed: " + run);
  fs::remove(copy);
  size_t lost = 0;
  std::string first_lost;
  for (const auto& [index, crc] : acked) {
    char name[32];
    std::snprintf(name, sizeof name, "%06u.png", index);
    const std::string bytes = readText(out / name);
    if (!bytes.empty() && ngpmpc::crc32Of(bytes) == crc) continue;
    if (lost++ == 0)
      first_lost = "first=" + std::to_string(index) + " (" + std::to_string(bytes.size()) +
                   " bytes on the disk)";
  }
  fs::remove_all(out);
  return report(state, "image", acked.size(), lost, first_lost);
}

}  // namespace

int main(int argc, char** argv) {
  try {
    std::map<std::string, std::string> args;
    for (int i = 2; i + 1 < argc; i += 2) args[argv[i]] = argv[i + 1];
    const std::string mode = argc > 1 ? argv[1] : "";
    if (mode == "upload" && args.count("--target") && args.count("--state"))
      return upload(args["--target"], args["--state"]);
    if (mode == "check-image" && args.count("--image") && args.count("--state"))
      return checkImage(args["--image"], args["--state"]);
    std::fprintf(stderr,
                 "usage: power_cut_client upload --target HOST:PORT --state DIR\n"
                 "       power_cut_client check-image --image DISK --state DIR\n");
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "power_cut_client: %s\n", e.what());
    return 2;
  }
}
