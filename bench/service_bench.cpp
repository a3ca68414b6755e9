// Reconstruction-server throughput on loopback: frame upload (frames/s and MB/s for 640 x 480
// and 1920 x 1080 JPEGs, each frame acknowledged only once synced to disk) and ESDF download
// (the default 300 x 250 x 90 grid, chunked, checksum verified). ngpmpc-server runs as a separate
// process on a data directory of this machine's disk. Then load: R simulated robots upload F
// frames each (one frame per call, paced at a camera rate) while J reconstruction jobs train;
// the acknowledgement latency (p50, p99, max), the server's peak resident memory and a check
// that every acknowledged frame is stored with its CRC.
//   service_bench [--frames-vga N] [--frames-hd N] [--data DIR]
//                 [--load-robots 8] [--load-frames 120] [--load-jobs 2] [--load-fps 15]

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <thread>

#include "bench_util.h"
#include "ngpmpc/common/crc32.h"
#include "ngpmpc/robot/reconstruction_client.h"

namespace fs = std::filesystem;
using namespace ngpmpc;

namespace {

std::vector<robot::UploadFrame> syntheticJpegs(int width, int height, int n) {
  std::vector<robot::UploadFrame> frames;
  cv::Mat base(height, width, CV_8UC3);
  cv::randu(base, 0, 255);
  cv::GaussianBlur(base, base, cv::Size(0, 0), 3.0);  // camera-like texture, not white noise
  for (int i = 0; i < n; ++i) {
    cv::Mat img = base.clone();
    cv::putText(img, std::to_string(i), cv::Point(width / 4, height / 2), cv::FONT_HERSHEY_SIMPLEX,
                height / 100.0, cv::Scalar(255, 255, 255), 3);
    std::vector<uchar> jpeg;
    cv::imencode(".jpg", img, jpeg, {cv::IMWRITE_JPEG_QUALITY, 90});
    robot::UploadFrame f;
    f.index = uint32_t(i);
    f.encoding = robot::rpb::JPEG;
    f.T_base_camera.translation() = Eigen::Vector3d(0.5, 0.01 * i, 0.6);
    f.bytes.assign(jpeg.begin(), jpeg.end());
    frames.push_back(std::move(f));
  }
  return frames;
}

}  // namespace

int main(int argc, char** argv) {
  int frames_vga = 200, frames_hd = 60;
  int load_robots = 8, load_frames = 120, load_jobs = 2;
  double load_fps = 15;
  fs::path data = fs::temp_directory_path() / ("ngpmpc_service_bench_" + std::to_string(getpid()));
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--frames-vga")) frames_vga = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--frames-hd")) frames_hd = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--data")) data = argv[i + 1];
    if (!std::strcmp(argv[i], "--load-robots")) load_robots = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--load-frames")) load_frames = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--load-jobs")) load_jobs = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--load-fps")) load_fps = std::atof(argv[i + 1]);
  }
  bench::printMachine("service_bench");
  fs::remove_all(data);
  fs::create_directories(data);
  const fs::path port_file = data / "port";
  std::fflush(stdout);
  const pid_t server = fork();
  if (server == 0) {
    const std::string log = (data / "server.log").string();
    freopen(log.c_str(), "w", stdout);
    freopen(log.c_str(), "a", stderr);
    execl(NGPMPC_SERVER, NGPMPC_SERVER, "--data", (data / "store").c_str(), "--listen",
          "127.0.0.1:0", "--port-file", port_file.c_str(), "--log-level", "warn", "--workers",
          std::to_string(std::max(1, load_jobs)).c_str(), nullptr);
    _exit(127);
  }
  for (int i = 0; i < 1000 && !fs::exists(port_file); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  int port = 0;
  std::ifstream(port_file) >> port;
  robot::ClientOptions options;
  options.target = "127.0.0.1:" + std::to_string(port);
  options.call_timeout_s = 600;
  robot::ReconstructionClient client(options);
  client.waitUntilServing(10);
  std::printf("# data directory %s (fsync per frame)\n", data.c_str());
  std::printf("%-12s %7s %10s %10s %10s\n", "upload", "frames", "KiB/frame", "frames/s", "MB/s");
  for (const auto& [w, h, n] : {std::tuple{640, 480, frames_vga}, {1920, 1080, frames_hd}}) {
    const std::vector<robot::UploadFrame> frames = syntheticJpegs(w, h, n);
    double bytes = 0;
    for (const auto& f : frames) bytes += double(f.bytes.size());
    const CameraIntrinsics k = CameraIntrinsics::fromFov(w, h, 60);
    const std::string scan =
        client
            .createScan(k, Eigen::AlignedBox3d(Eigen::Vector3d(0, -0.3, 0),
                                               Eigen::Vector3d(0.75, 0.3, 0.225)))
            .scan_id();
    const double s = bench::seconds([&] { client.upload(scan, frames); });
    std::printf("%4dx%-7d %7d %10.1f %10.1f %10.2f\n", w, h, n, bytes / n / 1024, n / s,
                bytes / s / 1e6);
  }

  // ESDF download: a 1-step job on a small rendered scan gives the default 300 x 250 x 90 grid.
  const fs::path scan_dir = data / "scan";
  const std::string render = std::string(NGPMPC_CLI) + " --quiet render " + NGPMPC_SOURCE_DIR +
                             "/sim/scenes/tabletop-1.json --out " + scan_dir.string() +
                             " --views 8 --width 64 --height 48 > /dev/null 2>&1";
  if (std::system(render.c_str()) != 0) return 1;
  CameraIntrinsics k;
  Eigen::AlignedBox3d workspace;
  const auto frames =
      robot::ReconstructionClient::framesOfDataset(scan_dir / "transforms.json", &k, &workspace);
  const std::string scan = client.createScan(k, workspace).scan_id();
  client.upload(scan, frames);
  robot::rpb::JobOptions o;
  o.set_iterations(1);
  o.set_samples_per_batch(4096);
  const std::string job = client.startReconstruction(scan, o).job_id();
  const robot::rpb::Job done = client.watch(job, 900);
  if (done.state() != robot::rpb::JOB_SUCCEEDED) {
    std::fprintf(stderr, "job failed: %s\n", done.error().c_str());
    return 1;
  }
  std::printf("%-22s %12s %10s %10s\n", "download", "MB", "seconds", "MB/s");
  for (uint32_t chunk : {256u << 10, 1u << 20, 4u << 20}) {
    DenseGrid grid;
    const int repeats = 5;
    const double s = bench::seconds([&] {
                       for (int r = 0; r < repeats; ++r) grid = client.fetchEsdf(job, chunk);
                     }) /
                     repeats;
    const double mb = double(grid.values().size()) * 4 / 1e6;
    std::printf("esdf %4u KiB chunks     %12.1f %10.3f %10.1f\n", chunk >> 10, mb, s, mb / s);
  }
  {
    std::string vdb;
    const double s = bench::seconds([&] { vdb = client.fetchEsdfVdb(job); });
    std::printf("esdf.vdb 1 MiB chunks  %12.1f %10.3f %10.1f\n", vdb.size() / 1e6, s,
                vdb.size() / 1e6 / s);
  }

  // Load: robots upload while jobs train on the rendered scan.
  std::vector<std::string> jobs;
  for (int j = 0; j < load_jobs; ++j) {
    const std::string job_scan = client.createScan(k, workspace).scan_id();
    client.upload(job_scan, frames);
    robot::rpb::JobOptions long_job;
    long_job.set_iterations(100000);  // cancelled once the uploads are done
    long_job.set_samples_per_batch(16384);
    jobs.push_back(client.startReconstruction(job_scan, long_job).job_id());
  }
  for (const std::string& j : jobs)  // both training before the first frame goes out
    while (client.getJob(j).state() != robot::rpb::JOB_RUNNING)
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
  const std::vector<robot::UploadFrame> robot_frames = syntheticJpegs(640, 480, load_frames);
  std::vector<std::vector<double>> latency_ms(load_robots);
  std::vector<std::string> robot_scans(load_robots);
  std::vector<std::string> errors(load_robots);
  const auto period = std::chrono::duration<double>(1.0 / load_fps);
  const double load_s = bench::seconds([&] {
    std::vector<std::thread> robots;
    for (int r = 0; r < load_robots; ++r)
      robots.emplace_back([&, r] {
        try {
          robot::ReconstructionClient own(options);  // one channel per robot, as in the field
          const CameraIntrinsics kk = CameraIntrinsics::fromFov(640, 480, 60);
          robot_scans[r] =
              own.createScan(kk, Eigen::AlignedBox3d(Eigen::Vector3d(0, -0.3, 0),
                                                     Eigen::Vector3d(0.75, 0.3, 0.225)))
                  .scan_id();
          auto next = std::chrono::steady_clock::now();
          for (const robot::UploadFrame& f : robot_frames) {
            std::this_thread::sleep_until(next);
            next += std::chrono::duration_cast<std::chrono::steady_clock::duration>(period);
            latency_ms[r].push_back(1e3 * bench::seconds([&] { own.upload(robot_scans[r], {f}); }));
          }
        } catch (const std::exception& e) {
          errors[r] = e.what();
        }
      });
    for (std::thread& t : robots) t.join();
  });
  std::vector<std::string> job_states;
  for (const std::string& j : jobs) {
    const robot::rpb::Job now = client.getJob(j);
    job_states.push_back(robot::rpb::JobState_Name(now.state()) + " at iteration " +
                         std::to_string(now.iteration()));
    client.cancelJob(j);
  }
  long peak_kb = 0;
  {
    std::ifstream status("/proc/" + std::to_string(server) + "/status");
    for (std::string line; std::getline(status, line);)
      if (line.rfind("VmHWM:", 0) == 0) peak_kb = std::atol(line.c_str() + 6);
  }
  size_t lost = 0, stored = 0;
  for (int r = 0; r < load_robots; ++r) {
    if (!errors[r].empty()) std::printf("robot %d: %s\n", r, errors[r].c_str());
    if (robot_scans[r].empty()) continue;
    std::map<uint32_t, uint32_t> crc;
    const robot::rpb::Scan scan = client.getScan(robot_scans[r]);
    for (const auto& f : scan.frames()) crc[f.frame_index()] = f.crc32();
    for (const robot::UploadFrame& f : robot_frames) {
      const auto it = crc.find(f.index);
      (it != crc.end() && it->second == crc32Of(f.bytes) ? stored : lost) += 1;
    }
  }
  std::vector<double> all;
  for (const auto& v : latency_ms) all.insert(all.end(), v.begin(), v.end());
  std::sort(all.begin(), all.end());
  const auto pct = [&](double p) {
    return all.empty() ? 0.0 : all[std::min(all.size() - 1, size_t(p * (all.size() - 1) + 0.5))];
  };
  std::printf(
      "load: %d robots x %d frames (640 x 480 JPEG, one per call, %.0f fps each) while "
      "%d jobs train, %.1f s\n",
      load_robots, load_frames, load_fps, load_jobs, load_s);
  for (size_t j = 0; j < job_states.size(); ++j)
    std::printf("load: job %zu was %s when the uploads ended\n", j, job_states[j].c_str());
  std::printf("load: acknowledgement latency ms p50 %.1f p99 %.1f max %.1f (%zu frames)\n",
              pct(0.5), pct(0.99), all.empty() ? 0.0 : all.back(), all.size());
  std::printf("load: server peak RSS %.1f MiB; frames stored %zu, lost %zu\n", peak_kb / 1024.0,
              stored, lost);
  kill(server, SIGTERM);
  waitpid(server, nullptr, 0);
  fs::remove_all(data);
  return lost == 0 ? 0 : 1;
}
