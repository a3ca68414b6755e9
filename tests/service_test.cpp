// The reconstruction server over real gRPC on loopback: ngpmpc-server runs as a separate
// process (so that it can be killed with SIGKILL and restarted); this test is the client.
//
// Longer than the usual file, on purpose: every case shares one fixture (a server process, its
// data folder, the scan upload helpers and the status checks), and the bad-input table, the
// kill and restart cases, TLS and tokens read best beside each other against that one fixture.

#include <google/protobuf/descriptor.pb.h>
#include <gtest/gtest.h>
#include <sys/mount.h>
#include <zlib.h>

#include <cerrno>
#include <cstring>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <thread>

#include "child_process.h"
#include "ngpmpc/common/crc32.h"
#include "ngpmpc/common/esdf_vdb.h"
#include "ngpmpc/robot/reconstruction_client.h"
#include "reflection.grpc.pb.h"

namespace fs = std::filesystem;
using ngpmpc::robot::ClientOptions;
using ngpmpc::robot::ReconstructionClient;
using ngpmpc::robot::RpcError;
using ngpmpc::robot::UploadFrame;
namespace rpb = ngpmpc::robot::rpb;

namespace {

const fs::path kOut =
    fs::temp_directory_path() / ("ngpmpc_service_test_" + std::to_string(getpid()));
const std::string kToken = "s3cret-token-0123456789abcdef";

uint32_t crcOf(const std::string& bytes) { return ngpmpc::crc32Of(bytes); }

std::string readFile(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

int run(const std::string& cmd) { return std::system((cmd + " > /dev/null 2>&1").c_str()); }

/// A rendered scan of the bundled tabletop-1 scene, made once per size.
fs::path renderedScan(int views, int width, int height) {
  const fs::path dir = kOut / ("scan_" + std::to_string(views) + "_" + std::to_string(width));
  if (!fs::exists(dir / "transforms.json")) {
    const std::string cmd = std::string(NGPMPC_CLI) + " --quiet render " + NGPMPC_SOURCE_DIR +
                            "/sim/scenes/tabletop-1.json --out " + dir.string() + " --views " +
                            std::to_string(views) + " --width " + std::to_string(width) +
                            " --height " + std::to_string(height) + " --profile clean";
    EXPECT_EQ(run(cmd), 0) << cmd;
  }
  return dir / "transforms.json";
}

/// ngpmpc-server on a free loopback port with a data directory.
class Server {
 public:
  Server(const fs::path& data, const std::vector<std::string>& extra = {}) : data_(data) {
    static int n = 0;
    const fs::path port_file = kOut / ("port_" + std::to_string(++n));
    log_ = kOut / ("server_" + std::to_string(n) + ".log");
    std::vector<std::string> argv = {NGPMPC_SERVER, "--data",      data.string(),     "--listen",
                                     "127.0.0.1:0", "--port-file", port_file.string()};
    argv.insert(argv.end(), extra.begin(), extra.end());
    process_ = std::make_unique<ngpmpc::test::ChildProcess>(argv, log_.string());
    for (int i = 0; i < 3000 && !fs::exists(port_file); ++i) {
      if (process_->wait(0) >= 0) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    if (fs::exists(port_file)) std::ifstream(port_file) >> port_;
    EXPECT_GT(port_, 0) << "server did not start:\n" << process_->log();
  }
  std::string target() const { return "127.0.0.1:" + std::to_string(port_); }
  ngpmpc::test::ChildProcess& process() { return *process_; }
  std::string log() const { return process_->log(); }
  void kill9() {
    process_->signal(SIGKILL);
    process_->wait(10);
  }

 private:
  fs::path data_, log_;
  std::unique_ptr<ngpmpc::test::ChildProcess> process_;
  int port_ = 0;
};

ClientOptions optionsFor(const Server& s, const std::string& token = "") {
  ClientOptions o;
  o.target = s.target();
  o.token = token;
  o.call_timeout_s = 60;
  return o;
}

struct Dataset {
  ngpmpc::CameraIntrinsics intrinsics;
  Eigen::AlignedBox3d workspace;
  std::vector<UploadFrame> frames;
};

Dataset load(const fs::path& transforms) {
  Dataset d;
  d.frames = ReconstructionClient::framesOfDataset(transforms, &d.intrinsics, &d.workspace);
  return d;
}

class ServiceTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { fs::create_directories(kOut); }
  static void TearDownTestSuite() {
    if (!::testing::Test::HasFailure()) fs::remove_all(kOut);
  }
  fs::path freshDataDir(const std::string& name) {
    const fs::path d = kOut / ("data_" + name);
    fs::remove_all(d);
    return d;
  }
};

rpb::JobOptions smallJob(uint32_t iterations) {
  rpb::JobOptions o;
  o.set_iterations(iterations);
  o.set_samples_per_batch(8192);
  o.set_esdf_voxel_m(0.02);
  o.set_seed(3);
  return o;
}

// Everything the store shows a client, plus the frame files on disk: equal before and after a
// refused request.
std::string storeSnapshot(ReconstructionClient& client, const fs::path& data) {
  std::string s;
  for (const rpb::Scan& listed : client.listScans()) {
    rpb::Scan full = client.getScan(listed.scan_id());
    s += full.SerializeAsString();
  }
  for (const auto& e : fs::recursive_directory_iterator(data / "scans"))
    if (e.is_regular_file()) s += e.path().string() + ":" + std::to_string(e.file_size()) + ";";
  return s;
}

}  // namespace

// Upload a rendered bundled scene, reconstruct with a small budget and download the ESDF: it
// equals `ngpmpc reconstruct` on the same images with the same settings and seed, its checksum
// holds, and the mesh and the .vdb are the offline files byte for byte.
TEST_F(ServiceTest, ReconstructionOverGrpcEqualsOfflineResult) {
  const fs::path transforms = renderedScan(24, 160, 120);
  const Dataset d = load(transforms);
  Server server(freshDataDir("e2e"));
  ReconstructionClient client(optionsFor(server));
  client.waitUntilServing(10);
  const rpb::Scan scan = client.createScan(d.intrinsics, d.workspace, "panda_link0", "e2e", 24);
  EXPECT_EQ(client.upload(scan.scan_id(), d.frames).stored, 24u);

  const rpb::Job queued = client.startReconstruction(scan.scan_id(), smallJob(20));
  EXPECT_EQ(queued.state(), rpb::JOB_QUEUED);
  EXPECT_EQ(queued.iterations_total(), 20u);
  std::set<int> stages;
  uint32_t max_iteration = 0;
  const rpb::Job done = client.watch(
      queued.job_id(), 300,
      [&](const rpb::Job& j) {
        stages.insert(int(j.stage()));
        max_iteration = std::max(max_iteration, j.iteration());
      },
      0.05);
  ASSERT_EQ(done.state(), rpb::JOB_SUCCEEDED) << done.error();
  EXPECT_TRUE(stages.count(rpb::STAGE_TRAINING));
  EXPECT_EQ(max_iteration, 20u);
  EXPECT_EQ(done.summary().frames_train(), 24u);

  const ngpmpc::DenseGrid esdf = client.fetchEsdf(done.job_id(), 64 << 10);  // checksum checked

  const fs::path offline = kOut / "offline";
  const std::string cmd = std::string(NGPMPC_CLI) + " --quiet reconstruct " + transforms.string() +
                          " --out " + offline.string() +
                          " --iterations 20 --samples-per-batch 8192 --esdf-voxel 0.02 --seed 3";
  ASSERT_EQ(run(cmd), 0) << cmd;
  const ngpmpc::DenseGrid expected = ngpmpc::readDenseGrid(offline / "esdf.esdf");
  EXPECT_EQ(esdf.spec().dims, expected.spec().dims);
  EXPECT_EQ(esdf.spec().origin_m, expected.spec().origin_m);
  EXPECT_EQ(esdf.spec().voxel_size_m, expected.spec().voxel_size_m);
  ASSERT_EQ(esdf.values().size(), expected.values().size());
  size_t different = 0;
  for (size_t i = 0; i < esdf.values().size(); ++i)
    different += std::memcmp(&esdf.values()[i], &expected.values()[i], 4) != 0;
  EXPECT_EQ(different, 0u) << "of " << esdf.values().size() << " values";
  EXPECT_TRUE(client.fetchMesh(done.job_id()) == readFile(offline / "mesh.ply"));
  // The .vdb holds a random file UUID: compare what it stores.
  const fs::path vdb = kOut / "downloaded.vdb";
  std::ofstream(vdb, std::ios::binary) << client.fetchEsdfVdb(done.job_id());
  const ngpmpc::DenseGrid from_vdb = ngpmpc::readEsdfVdb(vdb);
  EXPECT_EQ(from_vdb.spec().dims, expected.spec().dims);
  EXPECT_TRUE(from_vdb.values() == expected.values());
}

// kill -9 during an upload of 100 frames, restart: every acknowledged frame is stored intact,
// the client resumes from the first unacknowledged one and the scan completes.
TEST_F(ServiceTest, KillDuringUploadKeepsAcknowledgedFramesAndResumes) {
  const Dataset d = load(renderedScan(100, 96, 72));
  ASSERT_EQ(d.frames.size(), 100u);
  const fs::path data = freshDataDir("kill");
  std::string scan_id;
  std::set<uint32_t> acked;
  {
    Server server(data);
    ReconstructionClient client(optionsFor(server));
    client.waitUntilServing(10);
    scan_id = client.createScan(d.intrinsics, d.workspace).scan_id();
    std::atomic<bool> killed{false};
    try {
      client.upload(scan_id, d.frames, [&](const rpb::FrameAck& ack) {
        acked.insert(ack.frame_index());
        if (acked.size() == 37 && !killed.exchange(true)) server.process().signal(SIGKILL);
      });
      FAIL() << "the upload outlived the server";
    } catch (const RpcError& e) {
      EXPECT_EQ(e.code(), grpc::StatusCode::UNAVAILABLE) << e.what();
    }
    server.process().wait(10);
  }
  ASSERT_GE(acked.size(), 37u);
  ASSERT_LT(acked.size(), 100u);
  Server server(data);
  ReconstructionClient client(optionsFor(server));
  client.waitUntilServing(10);
  const rpb::Scan after = client.getScan(scan_id);
  std::map<uint32_t, uint32_t> stored;
  for (const rpb::StoredFrame& f : after.frames()) stored[f.frame_index()] = f.crc32();
  for (uint32_t i : acked) {
    ASSERT_TRUE(stored.count(i)) << "acknowledged frame " << i << " lost";
    EXPECT_EQ(stored[i], crcOf(d.frames[i].bytes)) << "frame " << i;
    char name[32];
    std::snprintf(name, sizeof name, "%06u.png", i);
    EXPECT_TRUE(readFile(data / "scans" / scan_id / "frames" / name) == d.frames[i].bytes)
        << "frame " << i << " differs on disk";
  }
  // Nothing beyond what was sent before the kill, and no temporary files left.
  EXPECT_LE(stored.size(), acked.size() + 2);
  for (const auto& e : fs::directory_iterator(data / "scans" / scan_id / "frames"))
    EXPECT_NE(e.path().filename().string().rfind(".tmp", 0), 0u) << e.path();

  uint32_t first_sent = UINT32_MAX;
  const auto resumed = client.uploadWithRetry(scan_id, d.frames, 30, [&](const rpb::FrameAck& a) {
    first_sent = std::min(first_sent, a.frame_index());
  });
  EXPECT_EQ(resumed.skipped, stored.size());
  EXPECT_EQ(first_sent, uint32_t(stored.size()));  // the first unacknowledged index
  const rpb::Scan complete = client.getScan(scan_id);
  ASSERT_EQ(complete.frame_count(), 100u);
  for (const rpb::StoredFrame& f : complete.frames())
    EXPECT_EQ(f.crc32(), crcOf(d.frames[f.frame_index()].bytes)) << f.frame_index();
}

// Eight clients upload at once while a job trains: no frame is lost or lands in another scan.
// The training job is then cancelled and stops within one step.
TEST_F(ServiceTest, ConcurrentUploadsWhileTrainingAndCancellation) {
  const Dataset d = load(renderedScan(100, 96, 72));
  Server server(freshDataDir("concurrent"));
  ReconstructionClient client(optionsFor(server));
  client.waitUntilServing(10);
  const std::string train_scan = client.createScan(d.intrinsics, d.workspace).scan_id();
  client.upload(train_scan, std::vector<UploadFrame>(d.frames.begin(), d.frames.begin() + 20));
  rpb::JobOptions long_job = smallJob(100000);
  long_job.set_samples_per_batch(16384);
  const rpb::Job job = client.startReconstruction(train_scan, long_job);
  for (int i = 0; i < 200 && client.getJob(job.job_id()).iteration() < 2; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  ASSERT_EQ(client.getJob(job.job_id()).state(), rpb::JOB_RUNNING);
  // Two more jobs wait behind the running one, next first (position 0).
  const rpb::Job second = client.startReconstruction(train_scan, smallJob(10));
  const rpb::Job third = client.startReconstruction(train_scan, smallJob(10));
  EXPECT_EQ(second.state(), rpb::JOB_QUEUED);
  EXPECT_EQ(second.queue_position(), 0u);
  EXPECT_EQ(third.queue_position(), 1u);

  constexpr int kClients = 8, kFrames = 30;
  std::vector<std::string> scans(kClients);
  std::vector<std::vector<UploadFrame>> sent(kClients);
  std::vector<std::thread> threads;
  std::atomic<int> failures{0};
  for (int c = 0; c < kClients; ++c) {
    for (int k = 0; k < kFrames; ++k) {  // each client its own images in its own order
      UploadFrame f = d.frames[size_t((c * 11 + k * 3) % 100)];
      f.index = uint32_t(k);
      sent[c].push_back(f);
    }
    threads.emplace_back([&, c] {
      try {
        ReconstructionClient mine(optionsFor(server));
        scans[c] = mine.createScan(d.intrinsics, d.workspace, "base", "client " + std::to_string(c))
                       .scan_id();
        ClientOptions small_chunks = optionsFor(server);
        small_chunks.chunk_bytes = 4096;  // many interleaved messages
        ReconstructionClient(small_chunks).upload(scans[c], sent[c]);
      } catch (const std::exception& e) {
        ADD_FAILURE() << "client " << c << ": " << e.what();
        ++failures;
      }
    });
  }
  for (std::thread& t : threads) t.join();
  ASSERT_EQ(failures, 0);
  EXPECT_EQ(client.getJob(job.job_id()).state(), rpb::JOB_RUNNING);
  for (int c = 0; c < kClients; ++c) {
    const rpb::Scan s = client.getScan(scans[c]);
    ASSERT_EQ(s.frame_count(), uint32_t(kFrames)) << "client " << c;
    for (const rpb::StoredFrame& f : s.frames())
      EXPECT_EQ(f.crc32(), crcOf(sent[c][f.frame_index()].bytes))
          << "client " << c << " frame " << f.frame_index();
  }

  // A client's deadline ends its own watch, not the job.
  const auto w0 = std::chrono::steady_clock::now();
  try {
    client.watch(job.job_id(), 1.0);
    ADD_FAILURE() << "the watch outlived its deadline";
  } catch (const RpcError& e) {
    EXPECT_EQ(e.code(), grpc::StatusCode::DEADLINE_EXCEEDED) << e.what();
  }
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - w0).count(), 3.0);
  EXPECT_EQ(client.getJob(job.job_id()).state(), rpb::JOB_RUNNING);
  // A scan with an active job cannot be deleted.
  try {
    client.deleteScan(train_scan);
    ADD_FAILURE() << "deleted a scan under a running job";
  } catch (const RpcError& e) {
    EXPECT_EQ(e.code(), grpc::StatusCode::FAILED_PRECONDITION) << e.what();
  }

  // Cancel the queued jobs (at once) and the running one (within a training step).
  EXPECT_EQ(client.cancelJob(second.job_id()).state(), rpb::JOB_CANCELLED);
  EXPECT_EQ(client.getJob(third.job_id()).queue_position(), 0u);
  EXPECT_EQ(client.cancelJob(third.job_id()).state(), rpb::JOB_CANCELLED);
  const uint32_t before = client.getJob(job.job_id()).iteration();
  const auto t0 = std::chrono::steady_clock::now();
  client.cancelJob(job.job_id());
  const rpb::Job cancelled = client.watch(job.job_id(), 30, nullptr, 0.05);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(cancelled.state(), rpb::JOB_CANCELLED);
  EXPECT_LE(cancelled.iteration(), before + 3);
  std::printf("cancel: %.3f s, %u iterations after the request\n", seconds,
              cancelled.iteration() - before);
  try {
    client.cancelJob(job.job_id());
    ADD_FAILURE() << "cancelling an ended job succeeded";
  } catch (const RpcError& e) {
    EXPECT_EQ(e.code(), grpc::StatusCode::FAILED_PRECONDITION);
  }
  // Once no job is active the scan, its frames and its jobs go.
  client.deleteScan(train_scan);
  for (const rpb::Scan& s : client.listScans()) EXPECT_NE(s.scan_id(), train_scan);
  EXPECT_FALSE(fs::exists(kOut / "data_concurrent" / "scans" / train_scan));
  try {
    client.getJob(job.job_id());
    ADD_FAILURE() << "the deleted scan's job is still there";
  } catch (const RpcError& e) {
    EXPECT_EQ(e.code(), grpc::StatusCode::NOT_FOUND);
  }
}

namespace {

void appendChunk(std::string& png, const char* type, const std::string& data) {
  auto be32 = [&](uint32_t v) {
    for (int s = 24; s >= 0; s -= 8) png.push_back(char((v >> s) & 0xff));
  };
  be32(uint32_t(data.size()));
  const std::string body = std::string(type, 4) + data;
  png += body;
  be32(crcOf(body));
}

/// A structurally valid PNG container whose header declares width x height.
std::string pngDeclaring(uint32_t width, uint32_t height) {
  std::string png("\x89PNG\r\n\x1a\n", 8);
  std::string ihdr;
  for (uint32_t v : {width, height})
    for (int s = 24; s >= 0; s -= 8) ihdr.push_back(char((v >> s) & 0xff));
  ihdr += std::string("\x08\x02\x00\x00\x00", 5);  // 8-bit RGB
  appendChunk(png, "IHDR", ihdr);
  appendChunk(png, "IDAT", std::string("\x78\x9c\x03\x00\x00\x00\x00\x01", 8));
  appendChunk(png, "IEND", "");
  return png;
}

rpb::FrameHeader headerOf(const std::string& scan_id, const UploadFrame& f) {
  rpb::FrameHeader h;
  h.set_scan_id(scan_id);
  h.set_frame_index(f.index);
  h.set_encoding(f.encoding);
  const Eigen::Matrix4d T = f.T_base_camera.matrix();
  for (int i = 0; i < 16; ++i) h.add_camera_to_base(T(i / 4, i % 4));
  h.set_size_bytes(f.bytes.size());
  return h;
}

/// Sends raw upload parts and returns the final status (acks are drained).
grpc::Status rawUpload(rpb::Reconstruction::Stub& stub, const std::string& token,
                       const std::vector<rpb::UploadFramesRequest>& parts) {
  grpc::ClientContext c;
  if (!token.empty()) c.AddMetadata("authorization", "Bearer " + token);
  c.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
  auto stream = stub.UploadFrames(&c);
  for (const auto& p : parts)
    if (!stream->Write(p)) break;
  stream->WritesDone();
  rpb::FrameAck ack;
  while (stream->Read(&ack)) {
  }
  return stream->Finish();
}

std::vector<rpb::UploadFramesRequest> frameParts(const rpb::FrameHeader& h,
                                                 const std::string& bytes) {
  std::vector<rpb::UploadFramesRequest> parts(2);
  *parts[0].mutable_header() = h;
  parts[1].set_data(bytes);
  return parts;
}

}  // namespace

// Each bad input of the table gets its status and a message naming the field and the limit, and
// the store is unchanged afterwards. The token is never written to the log.
TEST_F(ServiceTest, BadInputsGetTheirStatusAndChangeNothing) {
  const Dataset d = load(renderedScan(24, 160, 120));
  const fs::path data = freshDataDir("bad");
  const fs::path token_file = kOut / "tokens";
  std::ofstream(token_file) << "# accepted tokens\n" << kToken << "\n";
  Server server(data, {"--token-file", token_file.string(), "--max-message-bytes", "1048576"});
  ReconstructionClient client(optionsFor(server, kToken));
  client.waitUntilServing(10);
  const std::string scan =
      client.createScan(d.intrinsics, d.workspace, "base", "bad inputs").scan_id();
  client.upload(scan, std::vector<UploadFrame>(d.frames.begin(), d.frames.begin() + 3));
  auto stub = rpb::Reconstruction::NewStub(
      grpc::CreateChannel(server.target(), grpc::InsecureChannelCredentials()));

  const UploadFrame& good = d.frames[3];
  const cv::Mat decoded = cv::imdecode(
      cv::Mat(1, int(good.bytes.size()), CV_8UC1, const_cast<char*>(good.bytes.data())),
      cv::IMREAD_COLOR);
  std::vector<uchar> jpeg;
  cv::imencode(".jpg", decoded, jpeg);
  auto upload = [&](rpb::FrameHeader h, const std::string& bytes, const std::string& token) {
    h.set_size_bytes(bytes.size());
    return rawUpload(*stub, token, frameParts(h, bytes));
  };
  auto withBytes = [&](rpb::ImageEncoding encoding, const std::string& bytes) {
    rpb::FrameHeader h = headerOf(scan, good);
    h.set_encoding(encoding);
    return upload(h, bytes, kToken);
  };
  auto withPose = [&](int element, double value) {
    rpb::FrameHeader h = headerOf(scan, good);
    h.set_camera_to_base(element, value);
    return upload(h, good.bytes, kToken);
  };

  struct Case {
    const char* name;
    std::function<grpc::Status()> call;
    grpc::StatusCode code;
    const char* message;
  };
  const std::vector<Case> cases = {
      {"truncated JPEG",
       [&] {
         return withBytes(rpb::JPEG, std::string(jpeg.begin(), jpeg.begin() + jpeg.size() / 2));
       },
       grpc::StatusCode::INVALID_ARGUMENT, "truncated"},
      {"0 x 0 image", [&] { return withBytes(rpb::PNG, pngDeclaring(0, 0)); },
       grpc::StatusCode::INVALID_ARGUMENT, "0 x 0 has no pixels"},
      {"20000 x 20000 header", [&] { return withBytes(rpb::PNG, pngDeclaring(20000, 20000)); },
       grpc::StatusCode::RESOURCE_EXHAUSTED, "20000 x 20000 exceeds the limit of 8192 x 8192"},
      {"image of another size", [&] { return withBytes(rpb::PNG, pngDeclaring(64, 48)); },
       grpc::StatusCode::INVALID_ARGUMENT, "differs from the scan's intrinsics 160 x 120"},
      {"corrupt PNG",
       [&] {
         std::string bytes = good.bytes;
         bytes[bytes.size() / 2] ^= 0x40;
         return withBytes(rpb::PNG, bytes);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "fails its CRC"},
      {"NaN pose", [&] { return withPose(3, std::nan("")); }, grpc::StatusCode::INVALID_ARGUMENT,
       "camera_to_base[3]: not finite"},
      {"non-rigid rotation", [&] { return withPose(0, 1.2 * good.T_base_camera(0, 0) + 0.1); },
       grpc::StatusCode::INVALID_ARGUMENT, "rotation not orthonormal"},
      {"unknown scan",
       [&] {
         rpb::FrameHeader h = headerOf("scan-0123456789abcdef", good);
         return upload(h, good.bytes, kToken);
       },
       grpc::StatusCode::NOT_FOUND, "scan_id: no scan 'scan-0123456789abcdef'"},
      {"scan id that looks like a path",
       [&] {
         rpb::FrameHeader h = headerOf("../../etc/passwd", good);
         return upload(h, good.bytes, kToken);
       },
       grpc::StatusCode::NOT_FOUND, "scan_id: no scan"},
      {"duplicate index with other content",
       [&] {
         rpb::FrameHeader h = headerOf(scan, good);
         h.set_frame_index(0);
         return upload(h, good.bytes, kToken);
       },
       grpc::StatusCode::ALREADY_EXISTS, "frame_index: 0 is already stored with other content"},
      {"oversized message", [&] { return withBytes(rpb::PNG, std::string(1536 << 10, 'x')); },
       grpc::StatusCode::RESOURCE_EXHAUSTED, "larger than max"},
      {"frame over the size limit",
       [&] {
         rpb::FrameHeader h = headerOf(scan, good);
         h.set_size_bytes(20u << 20);
         std::vector<rpb::UploadFramesRequest> parts(1);
         *parts[0].mutable_header() = h;
         return rawUpload(*stub, kToken, parts);
       },
       grpc::StatusCode::RESOURCE_EXHAUSTED, "size_bytes: 20971520 exceeds the limit of 16777216"},
      {"data before a header",
       [&] {
         std::vector<rpb::UploadFramesRequest> parts(1);
         parts[0].set_data("abc");
         return rawUpload(*stub, kToken, parts);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "data: sent before a frame header"},
      {"missing token", [&] { return upload(headerOf(scan, good), good.bytes, ""); },
       grpc::StatusCode::UNAUTHENTICATED, "authorization: missing"},
      {"wrong token",
       [&] { return upload(headerOf(scan, good), good.bytes, "wrong-token-0123456789"); },
       grpc::StatusCode::UNAUTHENTICATED, "token refused"},
      {"NaN focal length",
       [&] {
         rpb::CreateScanRequest r;
         r.mutable_intrinsics()->set_width(160);
         r.mutable_intrinsics()->set_height(120);
         r.mutable_intrinsics()->set_fx(std::nan(""));
         r.mutable_intrinsics()->set_fy(100);
         r.mutable_intrinsics()->set_cx(80);
         r.mutable_intrinsics()->set_cy(60);
         grpc::ClientContext c;
         c.AddMetadata("authorization", "Bearer " + kToken);
         rpb::Scan out;
         return stub->CreateScan(&c, r, &out);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "intrinsics.fx"},
      {"iteration budget over the limit",
       [&] {
         rpb::StartReconstructionRequest r;
         r.set_scan_id(scan);
         r.mutable_options()->set_iterations(2000000);
         grpc::ClientContext c;
         c.AddMetadata("authorization", "Bearer " + kToken);
         rpb::Job out;
         return stub->StartReconstruction(&c, r, &out);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "options.iterations: 2000000 is outside [1, 1000000]"},
      {"unknown job",
       [&] {
         rpb::CancelJobRequest r;
         r.set_job_id("job-0000000000000000");
         grpc::ClientContext c;
         c.AddMetadata("authorization", "Bearer " + kToken);
         rpb::Job out;
         return stub->CancelJob(&c, r, &out);
       },
       grpc::StatusCode::NOT_FOUND, "job_id: no job"},
  };
  for (const Case& k : cases) {
    const std::string before = storeSnapshot(client, data);
    const grpc::Status status = k.call();
    EXPECT_EQ(status.error_code(), k.code)
        << k.name << ": " << RpcError::codeName(status.error_code()) << " "
        << status.error_message();
    EXPECT_NE(status.error_message().find(k.message), std::string::npos)
        << k.name << ": message \"" << status.error_message() << "\" lacks \"" << k.message << "\"";
    EXPECT_TRUE(storeSnapshot(client, data) == before) << k.name << " changed the store";
  }
  // A repeat of a stored frame with the same content is acknowledged and changes nothing.
  const std::string before = storeSnapshot(client, data);
  const auto again = client.upload(scan, {d.frames[0]});
  EXPECT_EQ(again.skipped, 1u);
  rpb::FrameHeader h0 = headerOf(scan, d.frames[0]);
  EXPECT_TRUE(rawUpload(*stub, kToken, frameParts(h0, d.frames[0].bytes)).ok());
  EXPECT_TRUE(storeSnapshot(client, data) == before);
  EXPECT_EQ(client.getScan(scan).frame_count(), 3u);
  EXPECT_EQ(client.getScan(scan).state(), rpb::SCAN_OPEN);
  EXPECT_EQ(server.log().find(kToken), std::string::npos) << "the token reached the log";
}

namespace {

rpb::Job waitForIteration(ReconstructionClient& client, const std::string& job_id,
                          uint32_t iteration) {
  rpb::Job j;
  for (int i = 0; i < 1200; ++i) {
    j = client.getJob(job_id);
    if (j.state() == rpb::JOB_RUNNING && j.iteration() >= iteration) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(25));
  }
  return j;
}

}  // namespace

// A job running when the server is killed is run again after the restart (or reported failed
// with its reason once it has used its attempts); a finished result survives a kill -9.
TEST_F(ServiceTest, RunningJobAfterCrashIsResumedOrFailedAndResultsSurvive) {
  const Dataset d = load(renderedScan(24, 160, 120));
  const fs::path data = freshDataDir("crash");
  std::string scan, first, second;
  {
    Server server(data);
    ReconstructionClient client(optionsFor(server));
    client.waitUntilServing(10);
    scan = client.createScan(d.intrinsics, d.workspace).scan_id();
    client.upload(scan, d.frames);
    first = client.startReconstruction(scan, smallJob(100000)).job_id();
    ASSERT_GE(waitForIteration(client, first, 2).iteration(), 2u);
    server.kill9();
  }
  {
    // One attempt allowed: the interrupted job is reported failed, with the reason.
    Server server(data, {"--max-attempts", "1"});
    ReconstructionClient client(optionsFor(server));
    client.waitUntilServing(10);
    const rpb::Job failed = client.getJob(first);
    EXPECT_EQ(failed.state(), rpb::JOB_FAILED);
    EXPECT_NE(failed.error().find("the server stopped during each of this job's 1 runs"),
              std::string::npos)
        << failed.error();
    second = client.startReconstruction(scan, smallJob(12)).job_id();
    ASSERT_GE(waitForIteration(client, second, 2).iteration(), 2u);
    server.kill9();
  }
  std::string esdf_crc;
  {
    // Two attempts (the default): the job runs again from the start and succeeds.
    Server server(data);
    ReconstructionClient client(optionsFor(server));
    client.waitUntilServing(10);
    const rpb::Job requeued = client.getJob(second);
    EXPECT_TRUE(requeued.state() == rpb::JOB_QUEUED || requeued.state() == rpb::JOB_RUNNING)
        << rpb::JobState_Name(requeued.state());
    const rpb::Job done = client.watch(second, 300);
    ASSERT_EQ(done.state(), rpb::JOB_SUCCEEDED) << done.error();
    EXPECT_EQ(done.attempts(), 2u);
    const ngpmpc::DenseGrid grid = client.fetchEsdf(second);
    esdf_crc = std::to_string(crcOf(std::string(reinterpret_cast<const char*>(grid.values().data()),
                                                grid.values().size() * 4)));
    server.kill9();
  }
  Server server(data);
  ReconstructionClient client(optionsFor(server));
  client.waitUntilServing(10);
  EXPECT_EQ(client.getJob(second).state(), rpb::JOB_SUCCEEDED);
  const ngpmpc::DenseGrid grid = client.fetchEsdf(second);  // its checksum holds
  EXPECT_EQ(std::to_string(crcOf(std::string(reinterpret_cast<const char*>(grid.values().data()),
                                             grid.values().size() * 4))),
            esdf_crc);
  EXPECT_EQ(client.getScan(scan).frame_count(), 24u);
}

// SIGTERM: health turns NOT_SERVING, new work is refused, the running job gets the grace period
// and is then queued again; the process exits 0 and the next start runs the job.
TEST_F(ServiceTest, SigtermShutsDownGracefullyAndRequeuesTheRunningJob) {
  const Dataset d = load(renderedScan(24, 160, 120));
  const fs::path data = freshDataDir("sigterm");
  std::string job;
  {
    Server server(data, {"--shutdown-grace", "1"});
    ReconstructionClient client(optionsFor(server));
    client.waitUntilServing(10);
    const std::string scan = client.createScan(d.intrinsics, d.workspace).scan_id();
    client.upload(scan, d.frames);
    job = client.startReconstruction(scan, smallJob(100000)).job_id();
    ASSERT_GE(waitForIteration(client, job, 2).iteration(), 2u);
    const auto t0 = std::chrono::steady_clock::now();
    server.process().signal(SIGTERM);
    EXPECT_EQ(server.process().wait(30), 0) << server.log();
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    EXPECT_LT(seconds, 10.0);
    EXPECT_NE(server.log().find("event=job_interrupted"), std::string::npos);
    EXPECT_NE(server.log().find("event=shutdown_done"), std::string::npos);
  }
  Server server(data);
  ReconstructionClient client(optionsFor(server));
  client.waitUntilServing(10);
  const rpb::Job again = waitForIteration(client, job, 1);
  EXPECT_EQ(again.state(), rpb::JOB_RUNNING);
  EXPECT_EQ(again.attempts(), 1u);  // a clean stop does not use up an attempt
  EXPECT_EQ(client.cancelJob(job).job_id(), job);
  EXPECT_EQ(client.watch(job, 30).state(), rpb::JOB_CANCELLED);
}

// TLS with client certificates (mutual TLS) and a bearer token on the same server: the right
// client gets through; no certificate, an untrusted server CA or plaintext do not.
TEST_F(ServiceTest, MutualTlsAndTokens) {
  if (std::system("openssl version > /dev/null 2>&1") != 0) GTEST_SKIP() << "no openssl";
  const fs::path pki = kOut / "pki";
  fs::create_directories(pki);
  const std::string p = pki.string() + "/";
  const std::string subj = " -subj /CN=";
  auto ok = [](const std::string& cmd) { return run(cmd) == 0; };
  ASSERT_TRUE(ok("openssl req -x509 -newkey rsa:2048 -nodes -days 2 -keyout " + p + "ca.key -out " +
                 p + "ca.pem" + subj + "ngpmpc-test-ca"));
  ASSERT_TRUE(ok("openssl req -x509 -newkey rsa:2048 -nodes -days 2 -keyout " + p +
                 "other.key -out " + p + "other.pem" + subj + "other-ca"));
  std::ofstream(pki / "san.ext") << "subjectAltName=DNS:localhost,IP:127.0.0.1\n";
  for (const std::string name : {"server", "client"}) {
    ASSERT_TRUE(ok("openssl req -newkey rsa:2048 -nodes -keyout " + p + name + ".key -out " + p +
                   name + ".csr" + subj + (name == "server" ? "localhost" : "robot-1")));
    ASSERT_TRUE(ok("openssl x509 -req -in " + p + name + ".csr -CA " + p + "ca.pem -CAkey " + p +
                   "ca.key -CAcreateserial -days 2 -extfile " + p + "san.ext -out " + p + name +
                   ".pem"));
  }
  const fs::path token_file = kOut / "tls_tokens";
  std::ofstream(token_file) << kToken << "\n";
  Server server(freshDataDir("tls"),
                {"--tls-cert", p + "server.pem", "--tls-key", p + "server.key", "--tls-client-ca",
                 p + "ca.pem", "--token-file", token_file.string()});
  ClientOptions good = optionsFor(server, kToken);
  good.target = "localhost:" + server.target().substr(server.target().find(':') + 1);
  good.tls_ca_file = p + "ca.pem";
  good.tls_cert_file = p + "client.pem";
  good.tls_key_file = p + "client.key";
  good.call_timeout_s = 5;
  ReconstructionClient client(good);
  client.waitUntilServing(10);
  EXPECT_TRUE(client.listScans().empty());

  auto refused = [&](ClientOptions o, grpc::StatusCode code) {
    try {
      ReconstructionClient(o).listScans();
      return std::string("accepted");
    } catch (const RpcError& e) {
      return e.code() == code ? std::string() : std::string(e.what());
    }
  };
  ClientOptions no_cert = good;
  no_cert.tls_cert_file.clear();
  no_cert.tls_key_file.clear();
  EXPECT_EQ(refused(no_cert, grpc::StatusCode::UNAVAILABLE), "");
  ClientOptions wrong_ca = good;
  wrong_ca.tls_ca_file = p + "other.pem";
  EXPECT_EQ(refused(wrong_ca, grpc::StatusCode::UNAVAILABLE), "");
  ClientOptions plaintext = optionsFor(server, kToken);
  plaintext.call_timeout_s = 5;
  EXPECT_EQ(refused(plaintext, grpc::StatusCode::UNAVAILABLE), "");
  ClientOptions no_token = good;
  no_token.token.clear();
  EXPECT_EQ(refused(no_token, grpc::StatusCode::UNAUTHENTICATED), "");
  EXPECT_EQ(server.log().find(kToken), std::string::npos);
}

// `ngpmpc-robot reconstruct`: the command-line client uploads a scan folder, follows the job and
// writes the ESDF and mesh; an unreachable server is a one-line error and a non-zero exit.
TEST_F(ServiceTest, RobotReconstructCommandWritesTheResults) {
  const fs::path transforms = renderedScan(24, 160, 120);
  Server server(freshDataDir("robot_cli"));
  const fs::path out = kOut / "robot_cli_out";
  const std::string cmd = std::string(NGPMPC_ROBOT) + " reconstruct --server " + server.target() +
                          " --scan " + transforms.string() + " --out " + out.string() +
                          " --iterations 2 --esdf-voxel 0.03 > " +
                          (kOut / "robot_cli.log").string() + " 2>&1";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << readFile(kOut / "robot_cli.log");
  const ngpmpc::DenseGrid esdf = ngpmpc::readDenseGrid(out / "esdf.esdf");
  EXPECT_GT(esdf.values().size(), 1000u);
  EXPECT_EQ(ngpmpc::readEsdfVdb(out / "esdf.vdb").spec().dims, esdf.spec().dims);
  EXPECT_TRUE(fs::exists(out / "mesh.ply"));
  const std::string report = readFile(out / "report.json");
  EXPECT_NE(report.find("ngpmpc-reconstruction/1"), std::string::npos);
  // A robot's scan trains on every frame by default (a held-out view is coverage lost).
  EXPECT_NE(report.find("\"held_out\":0"), std::string::npos) << report.substr(0, 400);
  EXPECT_NE(report.find("\"train\":24"), std::string::npos) << report.substr(0, 400);

  // `scan --camera folder:DIR`: a recorded scan uploaded as stored, with its poses (no arm).
  const fs::path summary = kOut / "folder_scan.json";
  const std::string folder = std::string(NGPMPC_ROBOT) + " scan --server " + server.target() +
                             " --camera folder:" + transforms.parent_path().string() + " --json " +
                             summary.string() + " > " + (kOut / "folder_scan.log").string() +
                             " 2>&1";
  ASSERT_EQ(std::system(folder.c_str()), 0) << readFile(kOut / "folder_scan.log");
  const std::string json = readFile(summary);
  EXPECT_NE(json.find("\"frames_on_server\": 24"), std::string::npos) << json;
  ReconstructionClient client(optionsFor(server));
  const Dataset d = load(transforms);
  for (const rpb::Scan& listed : client.listScans()) {
    if (listed.label().rfind("folder:", 0) != 0) continue;
    const rpb::Scan s = client.getScan(listed.scan_id());
    ASSERT_EQ(s.frames_size(), 24);
    for (const rpb::StoredFrame& f : s.frames())
      EXPECT_EQ(f.crc32(), crcOf(d.frames[f.frame_index()].bytes)) << f.frame_index();
  }

  const std::string unreachable = std::string(NGPMPC_ROBOT) +
                                  " reconstruct --server 127.0.0.1:1 --retry-s 0.5 --scan " +
                                  transforms.string() + " --out " + out.string() + " 2>&1";
  FILE* p = popen(unreachable.c_str(), "r");
  std::string text;
  char buf[512];
  while (fgets(buf, sizeof buf, p)) text += buf;
  EXPECT_NE(pclose(p), 0);
  EXPECT_NE(text.find("UNAVAILABLE"), std::string::npos) << text;
}

// Health answers without a token; reflection answers only when enabled and, like every method,
// only to a caller with a token: then it lists the services and describes them.
TEST_F(ServiceTest, HealthAndReflectionBehindTheToken) {
  namespace rfl = grpc::reflection::v1alpha;
  auto ask = [](const Server& s, const std::string& token, const rfl::ServerReflectionRequest& r,
                rfl::ServerReflectionResponse* out) {
    auto stub = rfl::ServerReflection::NewStub(
        grpc::CreateChannel(s.target(), grpc::InsecureChannelCredentials()));
    grpc::ClientContext c;
    c.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    if (!token.empty()) c.AddMetadata("authorization", "Bearer " + token);
    auto stream = stub->ServerReflectionInfo(&c);
    stream->Write(r);
    stream->WritesDone();
    while (stream->Read(out)) {
    }
    const grpc::Status status = stream->Finish();
    return status.ok() ? std::string("OK") : RpcError::codeName(status.error_code());
  };
  rfl::ServerReflectionRequest list;
  list.set_list_services("");
  const fs::path token_file = kOut / "health_tokens";
  std::ofstream(token_file) << kToken << "\n";
  Server with(freshDataDir("reflection_on"), {"--reflection", "--token-file", token_file.string()});
  ReconstructionClient(optionsFor(with)).waitUntilServing(10);  // no token needed for health
  rfl::ServerReflectionResponse response;
  EXPECT_EQ(ask(with, "", list, &response), "UNAUTHENTICATED");
  EXPECT_EQ(ask(with, std::string(kToken) + "x", list, &response), "UNAUTHENTICATED");
  ASSERT_EQ(ask(with, kToken, list, &response), "OK");
  std::string names;
  for (const auto& service : response.list_services_response().service())
    names += service.name() + " ";
  EXPECT_NE(names.find("ngpmpc.reconstruction.v1.Reconstruction"), std::string::npos) << names;
  EXPECT_NE(names.find("grpc.health.v1.Health"), std::string::npos) << names;
  // The service's file, which a tool such as grpcurl needs to build requests.
  rfl::ServerReflectionRequest symbol;
  symbol.set_file_containing_symbol("ngpmpc.reconstruction.v1.Reconstruction");
  ASSERT_EQ(ask(with, kToken, symbol, &response), "OK");
  ASSERT_GE(response.file_descriptor_response().file_descriptor_proto_size(), 1);
  google::protobuf::FileDescriptorProto file;
  ASSERT_TRUE(file.ParseFromString(response.file_descriptor_response().file_descriptor_proto(0)));
  EXPECT_EQ(file.package(), "ngpmpc.reconstruction.v1");
  ASSERT_EQ(file.service_size(), 1);
  EXPECT_GE(file.service(0).method_size(), 10);
  symbol.set_file_containing_symbol("no.such.Symbol");
  ASSERT_EQ(ask(with, kToken, symbol, &response), "OK");
  EXPECT_EQ(response.error_response().error_code(), int(grpc::StatusCode::NOT_FOUND));
  EXPECT_EQ(with.log().find(kToken), std::string::npos);

  Server without(freshDataDir("reflection_off"));
  EXPECT_EQ(ask(without, "", list, &response), "UNIMPLEMENTED");
}

// An address other machines can reach is served only with TLS and a token, or with an explicit
// --insecure that is logged as a warning.
TEST_F(ServiceTest, AnOpenListenAddressNeedsTlsAndATokenOrInsecure) {
  const auto start = [&](const std::string& name, const std::vector<std::string>& extra) {
    std::vector<std::string> argv = {
        NGPMPC_SERVER, "--data",      freshDataDir(name).string(),       "--listen",
        "0.0.0.0:0",   "--port-file", (kOut / (name + ".port")).string()};
    argv.insert(argv.end(), extra.begin(), extra.end());
    auto p = std::make_unique<ngpmpc::test::ChildProcess>(argv, (kOut / (name + ".log")).string());
    for (int i = 0; i < 1000 && !fs::exists(kOut / (name + ".port")) && p->wait(0) < 0; ++i)
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    return p;
  };
  auto refused = start("open_refused", {});
  EXPECT_EQ(refused->wait(10), 1);
  EXPECT_NE(refused->log().find("0.0.0.0:0 is reachable from other machines"), std::string::npos)
      << refused->log();
  EXPECT_NE(refused->log().find("--insecure"), std::string::npos);
  EXPECT_FALSE(fs::exists(kOut / "open_refused.port"));

  auto insecure = start("open_insecure", {"--insecure"});
  ASSERT_TRUE(fs::exists(kOut / "open_insecure.port")) << insecure->log();
  EXPECT_NE(insecure->log().find("event=insecure_listen"), std::string::npos) << insecure->log();
  // The warning is in the server's details too, for whoever connects later.
  int port = 0;
  std::ifstream(kOut / "open_insecure.port") >> port;
  ClientOptions o;
  o.target = "127.0.0.1:" + std::to_string(port);
  ReconstructionClient client(o);
  client.waitUntilServing(10);
  const rpb::ServerInfo info = client.serverInfo();
  EXPECT_TRUE(info.insecure());
  EXPECT_FALSE(info.loopback_only());
  EXPECT_FALSE(info.tls());
  EXPECT_FALSE(info.token_required());
  ASSERT_EQ(info.warnings_size(), 1);
  EXPECT_NE(info.warnings(0).find("--insecure: other machines can reach 0.0.0.0:0 in plaintext "
                                  "without a token"),
            std::string::npos)
      << info.warnings(0);
  // ngpmpc-robot server-info prints it and warns.
  const fs::path log = kOut / "open_insecure_info.log";
  const std::string cmd = std::string(NGPMPC_ROBOT) + " server-info --server " + o.target + " > " +
                          log.string() + " 2>&1";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << readFile(log);
  const std::string printed = readFile(log);
  EXPECT_NE(printed.find("\"insecure\": true"), std::string::npos) << printed;
  EXPECT_NE(printed.find("warning"), std::string::npos) << printed;
  EXPECT_NE(printed.find("\"max_streams\": 32"), std::string::npos) << printed;
  insecure->signal(SIGTERM);
  EXPECT_EQ(insecure->wait(20), 0);
}

// GetServerInfo: the version, how the server is secured and its limits as configured; behind
// the token like the rest of the service.
TEST_F(ServiceTest, ServerInfoReportsSecurityLimitsAndStore) {
  const std::string token = "0123456789abcdef-info";
  const fs::path token_file = kOut / "info.token";
  std::ofstream(token_file) << token << "\n";
  Server server(freshDataDir("info"), {"--token-file", token_file.string(), "--max-streams", "7",
                                       "--max-queued-jobs", "5", "--max-job-memory", "3145728000"});
  ReconstructionClient anonymous(optionsFor(server));
  anonymous.waitUntilServing(10);
  try {
    anonymous.serverInfo();
    ADD_FAILURE() << "GetServerInfo without the token succeeded";
  } catch (const RpcError& e) {
    EXPECT_EQ(e.code(), grpc::StatusCode::UNAUTHENTICATED) << e.what();
  }
  ReconstructionClient client(optionsFor(server, token));
  const rpb::ServerInfo info = client.serverInfo();
  EXPECT_FALSE(info.version().empty());
  EXPECT_TRUE(info.loopback_only());
  EXPECT_TRUE(info.token_required());
  EXPECT_FALSE(info.insecure());
  EXPECT_EQ(info.warnings_size(), 0);
  EXPECT_EQ(info.limits().max_streams(), 7u);
  EXPECT_EQ(info.limits().max_queued_jobs(), 5u);
  EXPECT_EQ(info.limits().max_job_memory_bytes(), 3000ull << 20);
  EXPECT_GT(info.free_bytes(), 0u);
  EXPECT_EQ(info.scans(), 0u);
  EXPECT_EQ(info.store_bytes(), 0u);
  client.createScan(ngpmpc::CameraIntrinsics::fromFov(64, 48, 60),
                    Eigen::AlignedBox3d(Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(0.2, 0.2, 0.1)));
  EXPECT_EQ(client.serverInfo().scans(), 1u);
}

// Streaming calls are capped (--max-streams) and an upload that sends nothing is closed after
// --stream-idle-s; the slot is then free again.
TEST_F(ServiceTest, StreamsAreCappedAndAnIdleUploadIsClosed) {
  Server server(freshDataDir("streams"), {"--max-streams", "1", "--stream-idle-s", "1"});
  ReconstructionClient(optionsFor(server)).waitUntilServing(10);
  auto stub = rpb::Reconstruction::NewStub(
      grpc::CreateChannel(server.target(), grpc::InsecureChannelCredentials()));
  const auto mesh_status = [&] {
    grpc::ClientContext c;
    c.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    rpb::GetResultRequest r;
    r.set_job_id("job-0000000000000000");
    auto reader = stub->GetMesh(&c, r);
    rpb::FileChunk chunk;
    while (reader->Read(&chunk)) {
    }
    return reader->Finish();
  };
  grpc::ClientContext idle_context;
  idle_context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
  auto idle = stub->UploadFrames(&idle_context);  // holds the only slot, sends nothing
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const grpc::Status refused = mesh_status();
  EXPECT_EQ(refused.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << refused.error_message();
  EXPECT_NE(refused.error_message().find("max_streams"), std::string::npos);
  const auto t0 = std::chrono::steady_clock::now();
  rpb::FrameAck ack;
  EXPECT_FALSE(idle->Read(&ack));  // closed by the server, not by the 30 s deadline
  EXPECT_FALSE(idle->Finish().ok());
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(10));
  EXPECT_NE(server.log().find("event=stream_idle_closed"), std::string::npos) << server.log();
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  EXPECT_EQ(mesh_status().error_code(), grpc::StatusCode::NOT_FOUND);  // the slot is free again
}

// A full disk from outside, as an operator meets it: the data folder on a 12 MiB tmpfs (skipped
// where mounting is not allowed). Uploads end in RESOURCE_EXHAUSTED, never INTERNAL; with the
// disk then filled to the last byte, DeleteScan still frees space and uploads go on; after
// kill -9 every acknowledged frame is there.
TEST_F(ServiceTest, AFullDiskIsResourceExhaustedAndDeleteScanFreesIt) {
  const fs::path mnt = kOut / "full_disk";
  fs::create_directories(mnt);
  if (::mount("ngpmpc-test", mnt.c_str(), "tmpfs", 0, "size=12m") != 0)
    GTEST_SKIP() << "cannot mount a tmpfs here: " << std::strerror(errno);
  struct Unmount {
    fs::path p;
    ~Unmount() { ::umount2(p.c_str(), MNT_DETACH); }
  } unmount{mnt};
  const Dataset d = load(renderedScan(24, 160, 120));
  std::map<std::string, size_t> acknowledged;  // scan -> frames
  std::string refusal;
  {
    Server server(mnt / "data");
    ReconstructionClient client(optionsFor(server));
    client.waitUntilServing(10);
    for (int n = 0; n < 200 && refusal.empty(); ++n) {
      const std::string scan = client.createScan(d.intrinsics, d.workspace).scan_id();
      try {
        client.upload(scan, d.frames, [&](const rpb::FrameAck&) { ++acknowledged[scan]; });
      } catch (const RpcError& e) {
        refusal = RpcError::codeName(e.code()) + ": " + e.serverMessage();
      }
    }
    EXPECT_EQ(refusal.rfind("RESOURCE_EXHAUSTED", 0), 0u) << refusal;
    EXPECT_GT(acknowledged.size(), 2u);
    {  // another program takes the rest
      std::ofstream filler(mnt / "filler", std::ios::binary);
      const std::string block(64 << 10, 'x');
      while (filler.write(block.data(), block.size())) {
      }
    }
    {
      std::ofstream filler(mnt / "filler", std::ios::binary | std::ios::app);
      while (filler.put('x')) {
      }
    }
    try {
      client.createScan(d.intrinsics, d.workspace);
      ADD_FAILURE() << "a scan was created on a full disk";
    } catch (const RpcError& e) {
      EXPECT_EQ(e.code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << e.what();
    }
    const std::string freed = acknowledged.begin()->first;
    client.deleteScan(freed);  // must succeed on the full disk
    acknowledged.erase(freed);
    fs::remove(mnt / "filler");
    const std::string again = client.createScan(d.intrinsics, d.workspace).scan_id();
    client.upload(again, std::vector<UploadFrame>(d.frames.begin(), d.frames.begin() + 4),
                  [&](const rpb::FrameAck&) { ++acknowledged[again]; });
    server.kill9();
  }
  Server server(mnt / "data");
  ReconstructionClient client(optionsFor(server));
  client.waitUntilServing(10);
  for (const auto& [scan, frames] : acknowledged)
    EXPECT_GE(size_t(client.getScan(scan).frame_count()), frames) << scan;
}

// Settings from a config file: a frames-per-scan limit of 2 refuses the third frame, names the
// limit, and keeps the two stored.
TEST_F(ServiceTest, ConfigFileLimits) {
  const Dataset d = load(renderedScan(24, 160, 120));
  const fs::path config = kOut / "server.toml";
  std::ofstream(config) << "# ngpmpc-server settings\nmax-frames-per-scan = 2\nworkers = 1\n";
  Server server(freshDataDir("config"), {"--config", config.string()});
  ReconstructionClient client(optionsFor(server));
  client.waitUntilServing(10);
  const std::string scan = client.createScan(d.intrinsics, d.workspace).scan_id();
  try {
    client.upload(scan, std::vector<UploadFrame>(d.frames.begin(), d.frames.begin() + 3));
    ADD_FAILURE() << "the third frame was accepted";
  } catch (const RpcError& e) {
    EXPECT_EQ(e.code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
    EXPECT_NE(e.serverMessage().find("the limit is 2"), std::string::npos) << e.what();
  }
  EXPECT_EQ(client.getScan(scan).frame_count(), 2u);
  try {
    client.createScan(d.intrinsics, d.workspace, "base", "", 3);
    ADD_FAILURE() << "a scan announcing 3 frames was accepted";
  } catch (const RpcError& e) {
    EXPECT_EQ(e.code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << e.what();
  }
}
