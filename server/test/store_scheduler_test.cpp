// The service's durable store and its job scheduler in one process (the gRPC layer and the
// process kills are tested from outside in tests/service_test.cpp).
#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <regex>
#include <thread>

#include <sqlite3.h>
#include <sys/mount.h>
#include <cerrno>
#include <cstring>

#include "ngpmpc/server/frame_store.h"
#include "ngpmpc/server/job_scheduler.h"
#include "ngpmpc/server/service.h"

namespace ngpmpc::server {
namespace {

namespace fs = std::filesystem;

class StoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) /
           ("ngpmpc-store-" +
            std::string(::testing::UnitTest::GetInstance()->current_test_info()->name()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  static pb::CreateScanRequest scanRequest() {
    pb::CreateScanRequest r;
    pb::CameraIntrinsics* k = r.mutable_intrinsics();
    k->set_width(64);
    k->set_height(48);
    k->set_fx(60);
    k->set_fy(60);
    k->set_cx(32);
    k->set_cy(24);
    r.mutable_workspace()->mutable_min()->set_x(0.4);
    r.mutable_workspace()->mutable_min()->set_y(-0.1);
    r.mutable_workspace()->mutable_min()->set_z(0.0);
    r.mutable_workspace()->mutable_max()->set_x(0.6);
    r.mutable_workspace()->mutable_max()->set_y(0.1);
    r.mutable_workspace()->mutable_max()->set_z(0.1);
    r.set_frame_id("panda_link0");
    return r;
  }

  // A PNG of a smooth pattern seen from a camera on a circle around the workspace, looking at
  // its centre.
  static std::pair<pb::FrameHeader, std::string> frame(const std::string& scan_id, uint32_t index,
                                                       int shade = 0) {
    cv::Mat image(48, 64, CV_8UC3);
    for (int v = 0; v < image.rows; ++v)
      for (int u = 0; u < image.cols; ++u)
        image.at<cv::Vec3b>(v, u) =
            cv::Vec3b(uint8_t(4 * u + shade), uint8_t(5 * v), uint8_t(40 + 10 * index));
    std::vector<uchar> png;
    cv::imencode(".png", image, png);
    const double a = 0.5 * index;
    const Eigen::Vector3d centre(0.5, 0, 0.05);
    const Eigen::Vector3d eye =
        centre + Eigen::Vector3d(0.3 * std::cos(a), 0.3 * std::sin(a), 0.25);
    const Eigen::Vector3d z = (centre - eye).normalized();
    const Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitZ()).normalized();
    const Eigen::Vector3d y = z.cross(x);
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    T.block<3, 1>(0, 0) = x;
    T.block<3, 1>(0, 1) = y;
    T.block<3, 1>(0, 2) = z;
    T.block<3, 1>(0, 3) = eye;
    pb::FrameHeader h;
    h.set_scan_id(scan_id);
    h.set_frame_index(index);
    h.set_encoding(pb::PNG);
    for (int i = 0; i < 16; ++i) h.add_camera_to_base(T(i / 4, i % 4));
    h.set_size_bytes(png.size());
    return {h, std::string(png.begin(), png.end())};
  }

  static Code codeOf(const std::function<void()>& f) {
    try {
      f();
    } catch (const ServiceError& e) {
      return e.code();
    }
    return Code::kOk;
  }

  fs::path dir_;
  FrameLimits limits_;
};

TEST_F(StoreTest, AcknowledgedFramesSurviveAReopenAndUnacknowledgedFilesDoNot) {
  std::string scan_id;
  {
    FrameStore store(dir_, limits_);
    scan_id = store.createScan(scanRequest()).scan_id();
    for (uint32_t i = 0; i < 3; ++i) {
      const auto [h, bytes] = frame(scan_id, i);
      const PutFrameResult r = store.putFrame(h, bytes);
      EXPECT_EQ(r.result, pb::FrameAck::STORED);
      EXPECT_EQ(r.frames_stored, i + 1);
      EXPECT_EQ(r.crc32, crc32Of(bytes));
    }
  }
  // What a crash between the write and the commit leaves: a temporary file and a frame file
  // that no row knows.
  const fs::path frames = dir_ / "scans" / scan_id / "frames";
  ASSERT_TRUE(fs::is_directory(frames));
  std::ofstream(frames / ".tmp-1-0-3.png") << "partial";
  std::ofstream(frames / "7.png") << "never acknowledged";
  FrameStore store(dir_, limits_);
  EXPECT_EQ(store.recovery().scans, 1);
  EXPECT_EQ(store.recovery().frames, 3);
  EXPECT_EQ(store.recovery().orphan_files_removed, 2);
  EXPECT_FALSE(fs::exists(frames / "7.png"));
  const pb::Scan scan = store.getScan(scan_id, true);
  ASSERT_EQ(scan.frames_size(), 3);
  for (uint32_t i = 0; i < 3; ++i)
    EXPECT_EQ(scan.frames(int(i)).crc32(), crc32Of(frame(scan_id, i).second));
}

TEST_F(StoreTest, ASecondUploadOfAFrameIsIdempotentAndAConflictChangesNothing) {
  FrameStore store(dir_, limits_);
  const std::string scan_id = store.createScan(scanRequest()).scan_id();
  const auto [h, bytes] = frame(scan_id, 0);
  EXPECT_EQ(store.putFrame(h, bytes).result, pb::FrameAck::STORED);
  EXPECT_EQ(store.putFrame(h, bytes).result, pb::FrameAck::ALREADY_STORED);
  const auto [h2, other] = frame(scan_id, 0, 9);
  EXPECT_NE(codeOf([&] { store.putFrame(h2, other); }), Code::kOk);
  const pb::Scan scan = store.getScan(scan_id, true);
  ASSERT_EQ(scan.frames_size(), 1);
  EXPECT_EQ(scan.frames(0).crc32(), crc32Of(bytes));
}

TEST_F(StoreTest, BadFramesAreRefusedByNameAndStoreNothing) {
  FrameStore store(dir_, limits_);
  const std::string scan_id = store.createScan(scanRequest()).scan_id();
  auto [h, bytes] = frame(scan_id, 0);
  pb::FrameHeader truncated = h;
  EXPECT_EQ(codeOf([&] { store.putFrame(truncated, bytes.substr(0, bytes.size() / 2)); }),
            Code::kInvalidArgument);
  pb::FrameHeader unknown = h;
  unknown.set_scan_id("scan-0000000000000000");
  EXPECT_EQ(codeOf([&] { store.putFrame(unknown, bytes); }), Code::kNotFound);
  pb::FrameHeader bad_pose = h;
  bad_pose.set_camera_to_base(0, 2.0);  // not a rotation
  try {
    store.putFrame(bad_pose, bytes);
    FAIL() << "a non-rigid pose was stored";
  } catch (const ServiceError& e) {
    EXPECT_EQ(e.code(), Code::kInvalidArgument);
    EXPECT_NE(std::string(e.what()).find("camera_to_base"), std::string::npos) << e.what();
  }
  EXPECT_EQ(store.getScan(scan_id, true).frames_size(), 0);
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(dir_ / "scans" / scan_id / "frames"))
    files.push_back(e.path());
  EXPECT_TRUE(files.empty());
}

TEST_F(StoreTest, DeleteScanRemovesItsFramesAndRows) {
  FrameStore store(dir_, limits_);
  const std::string scan_id = store.createScan(scanRequest()).scan_id();
  const auto [h, bytes] = frame(scan_id, 0);
  store.putFrame(h, bytes);
  store.deleteScan(scan_id);
  EXPECT_FALSE(fs::exists(dir_ / "scans" / scan_id));
  EXPECT_EQ(codeOf([&] { store.getScan(scan_id, false); }), Code::kNotFound);
  EXPECT_TRUE(store.listScans().empty());
}

TEST_F(StoreTest, DurableWriteReplacesTheWholeFileAndLeavesNoTemporary) {
  const fs::path path = dir_ / "result.json";
  writeFileDurably(path, "first");
  writeFileDurably(path, "second, longer");
  EXPECT_EQ(readAll(path), "second, longer");
  int entries = 0;
  for ([[maybe_unused]] const auto& e : fs::directory_iterator(dir_)) ++entries;
  EXPECT_EQ(entries, 1);
  EXPECT_EQ(codeOf([&] { writeFileDurably(dir_ / "missing" / "x", "y"); }), Code::kInternal);
}

// The store's own limits: a quota on its bytes and a cap on its scans are RESOURCE_EXHAUSTED
// naming the limit, and what was stored before stays.
TEST_F(StoreTest, QuotaAndScanCapAreResourceExhaustedAndKeepWhatIsStored) {
  const std::string probe = frame("scan-0000000000000000", 0).second;
  FrameLimits limits;
  limits.max_frame_bytes = 4096;
  limits.max_scan_bytes = 1 << 20;
  limits.max_store_bytes = 2 * probe.size() + probe.size() / 2;  // room for two frames
  limits.max_scans = 2;
  FrameStore store(dir_, limits);
  const std::string scan_id = store.createScan(scanRequest()).scan_id();
  for (uint32_t i = 0; i < 2; ++i) {
    const auto [h, bytes] = frame(scan_id, i);
    store.putFrame(h, bytes);
  }
  const auto [h, bytes] = frame(scan_id, 2);
  try {
    store.putFrame(h, bytes);
    ADD_FAILURE() << "a frame over the quota was stored";
  } catch (const ServiceError& e) {
    EXPECT_EQ(e.code(), Code::kResourceExhausted);
    EXPECT_NE(std::string(e.what()).find("max_store_bytes"), std::string::npos) << e.what();
  }
  EXPECT_EQ(store.getScan(scan_id, true).frames_size(), 2);
  EXPECT_EQ(store.storedBytes(), frame(scan_id, 0).second.size() + frame(scan_id, 1).second.size());
  store.createScan(scanRequest());
  try {
    store.createScan(scanRequest());
    ADD_FAILURE() << "a third scan was created";
  } catch (const ServiceError& e) {
    EXPECT_EQ(e.code(), Code::kResourceExhausted);
    EXPECT_NE(std::string(e.what()).find("max_scans"), std::string::npos) << e.what();
  }
  store.deleteScan(scan_id);  // frees its bytes: the next frame fits again
  EXPECT_EQ(store.storedBytes(), 0u);
}

// A real full disk (a 4 MiB tmpfs; skipped where mounting is not allowed): uploads are refused
// with RESOURCE_EXHAUSTED before the disk runs out, none acknowledged is lost, and when something
// else fills the disk to the last byte, DeleteScan still commits and frees the space.
TEST_F(StoreTest, AFullDiskRefusesUploadsAndDeleteScanStillFreesIt) {
  const fs::path mnt = dir_ / "disk";
  fs::create_directories(mnt);
  if (::mount("ngpmpc-test", mnt.c_str(), "tmpfs", 0, "size=4m") != 0)
    GTEST_SKIP() << "cannot mount a tmpfs here: " << std::strerror(errno);
  struct Unmount {
    fs::path p;
    ~Unmount() { ::umount2(p.c_str(), MNT_DETACH); }
  } unmount{mnt};
  const fs::path data = mnt / "data";
  std::vector<std::pair<std::string, uint32_t>> acknowledged;
  std::string first, second;
  {
    FrameStore store(data, limits_);
    first = store.createScan(scanRequest()).scan_id();
    second = store.createScan(scanRequest()).scan_id();
    // Frames of noise (incompressible) until the store refuses one.
    Code refused = Code::kOk;
    std::string message;
    for (uint32_t i = 0; i < 400 && refused == Code::kOk; ++i) {
      cv::Mat image(48, 64, CV_8UC3);
      cv::randu(image, cv::Scalar::all(0), cv::Scalar::all(255));
      std::vector<uchar> png;
      cv::imencode(".png", image, png);
      auto [h, bytes] = frame(i % 2 ? second : first, i / 2);
      bytes.assign(png.begin(), png.end());
      h.set_size_bytes(bytes.size());
      try {
        store.putFrame(h, bytes);
        acknowledged.emplace_back(h.scan_id(), h.frame_index());
      } catch (const ServiceError& e) {
        refused = e.code();
        message = e.what();
      }
    }
    ASSERT_EQ(refused, Code::kResourceExhausted) << message;
    EXPECT_NE(message.find("min_free_bytes"), std::string::npos) << message;
    EXPECT_GT(acknowledged.size(), 10u);
    // Another program takes the rest of the disk.
    {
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
    auto [h, bytes] = frame(first, 999);
    EXPECT_EQ(codeOf([&] { store.putFrame(h, bytes); }), Code::kResourceExhausted);
    EXPECT_EQ(codeOf([&] { store.createScan(scanRequest()); }), Code::kResourceExhausted);
    // The delete commits on the full disk and frees the scan's frames.
    const uint64_t free_before = store.freeBytes();
    ASSERT_EQ(codeOf([&] { store.deleteScan(first); }), Code::kOk);
    EXPECT_GT(store.freeBytes(), free_before + 10 * 1024);
    EXPECT_EQ(codeOf([&] { store.getScan(first, false); }), Code::kNotFound);
  }
  fs::remove(mnt / "filler");
  FrameStore store(data, limits_);  // and the other scan's acknowledged frames are all there
  const pb::Scan scan = store.getScan(second, true);
  size_t expected = 0;
  for (const auto& [id, index] : acknowledged) expected += id == second;
  EXPECT_EQ(size_t(scan.frames_size()), expected);
  EXPECT_TRUE(fs::exists(data / "reserve"));
}

// Folders without their database, or a database that is not a store's: the server refuses to
// start and deletes nothing.
TEST_F(StoreTest, AMissingOrForeignDatabaseIsRefusedAndNothingIsTouched) {
  std::string scan_id;
  {
    FrameStore store(dir_, limits_);
    scan_id = store.createScan(scanRequest()).scan_id();
    const auto [h, bytes] = frame(scan_id, 0);
    store.putFrame(h, bytes);
  }
  const fs::path frame_file = dir_ / "scans" / scan_id / "frames" / "000000.png";
  ASSERT_TRUE(fs::exists(frame_file));
  fs::rename(dir_ / "meta.sqlite", dir_ / "meta.sqlite.moved");
  fs::remove(dir_ / "meta.sqlite-wal");
  fs::remove(dir_ / "meta.sqlite-shm");
  try {
    FrameStore store(dir_, limits_);
    ADD_FAILURE() << "opened without its database";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("no meta.sqlite"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(fs::exists(frame_file));
  EXPECT_FALSE(fs::exists(dir_ / "meta.sqlite"));
  // Another application's database in its place.
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((dir_ / "meta.sqlite").c_str(), &db), SQLITE_OK);
    sqlite3_exec(db, "CREATE TABLE notes(text TEXT); INSERT INTO notes VALUES('mine');", nullptr,
                 nullptr, nullptr);
    sqlite3_close(db);
  }
  try {
    FrameStore store(dir_, limits_);
    ADD_FAILURE() << "opened a foreign database";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("not this server's metadata database"), std::string::npos)
        << e.what();
  }
  EXPECT_TRUE(fs::exists(frame_file));
  fs::remove(dir_ / "meta.sqlite");
  fs::rename(dir_ / "meta.sqlite.moved", dir_ / "meta.sqlite");
  FrameStore store(dir_, limits_);
  EXPECT_EQ(store.getScan(scan_id, true).frames_size(), 1);
}

// Results are checked against the manifest written with them: an altered or truncated file is
// DATA_LOSS when served, and a SUCCEEDED job whose files are gone is FAILED at the next open.
TEST_F(StoreTest, DamagedResultsAreDataLossNeverASilentlyShortFile) {
  const fs::path result = dir_ / "jobs" / "job-00000000000000aa" / "result";
  {
    FrameStore store(dir_, limits_);
    fs::create_directories(result);
    for (const char* name : {"mesh.ply", "esdf.esdf", "esdf.vdb", "report.json"})
      std::ofstream(result / name) << "contents of " << name;
    FrameStore::writeResultManifest(result);
    EXPECT_EQ(store.readResult("job-00000000000000aa", "mesh.ply"), "contents of mesh.ply");
    std::ofstream(result / "mesh.ply") << "contents of mesh.plx";  // same size, other bytes
    EXPECT_EQ(codeOf([&] { store.readResult("job-00000000000000aa", "mesh.ply"); }),
              Code::kDataLoss);
    fs::resize_file(result / "esdf.esdf", 4);
    try {
      store.readResult("job-00000000000000aa", "esdf.esdf");
      ADD_FAILURE() << "a truncated result was served";
    } catch (const ServiceError& e) {
      EXPECT_EQ(e.code(), Code::kDataLoss);
      EXPECT_NE(std::string(e.what()).find("is 4 bytes"), std::string::npos) << e.what();
    }
  }
}

TEST(ServerConfig, AnOpenListenAddressNeedsTlsAndATokenUnlessInsecure) {
  for (const char* a : {"127.0.0.1:50051", "127.1.2.3:0", "localhost:1", "[::1]:9", "unix:/x"})
    EXPECT_TRUE(isLoopbackAddress(a)) << a;
  for (const char* a : {"0.0.0.0:50051", "[::]:50051", "192.168.1.5:1", ":50051", "robot:1"})
    EXPECT_FALSE(isLoopbackAddress(a)) << a;
  ServerConfig c;
  c.data_dir = "/tmp/x";
  EXPECT_EQ(c.validate(), "");
  c.listen = "0.0.0.0:50051";
  EXPECT_NE(c.validate().find("neither is set"), std::string::npos) << c.validate();
  c.tokens = {"a-token-of-sixteen-chars"};
  EXPECT_NE(c.validate().find("TLS is not set"), std::string::npos) << c.validate();
  c.insecure = true;
  EXPECT_EQ(c.validate(), "");
  c.insecure = false;
  c.tls_cert_file = "cert.pem";
  c.tls_key_file = "key.pem";
  EXPECT_EQ(c.validate(), "");
}

class SchedulerTest : public StoreTest {
 protected:
  std::string scanWithFrames(FrameStore& store, uint32_t n) {
    const std::string scan_id = store.createScan(scanRequest()).scan_id();
    for (uint32_t i = 0; i < n; ++i) {
      const auto [h, bytes] = frame(scan_id, i);
      store.putFrame(h, bytes);
    }
    return scan_id;
  }
  static pb::JobOptions smallJob() {
    pb::JobOptions o;
    o.set_iterations(20);
    o.set_samples_per_batch(4096);
    o.set_esdf_voxel_m(0.02);
    o.set_mesh_voxel_m(0.01);
    o.set_holdout_every(-1);
    return o;
  }
  static pb::Job waitForEnd(JobScheduler& s, const std::string& job_id) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::minutes(5);
    uint64_t seen = 0;
    while (std::chrono::steady_clock::now() < until) {
      const pb::Job job = s.get(job_id);
      if (job.state() != pb::JOB_QUEUED && job.state() != pb::JOB_RUNNING) return job;
      seen = s.waitForChange(seen, std::chrono::steady_clock::now() + std::chrono::seconds(1));
    }
    ADD_FAILURE() << "job " << job_id << " did not end";
    return s.get(job_id);
  }
};

TEST_F(SchedulerTest, OptionsOutsideTheirRangesAreRefusedByFieldName) {
  FrameStore store(dir_, limits_);
  JobScheduler scheduler(store, {});
  const std::string scan_id = scanWithFrames(store, 2);
  const auto refused = [&](pb::JobOptions o, const std::string& field) {
    try {
      scheduler.submit(scan_id, o);
      ADD_FAILURE() << field << " was accepted";
    } catch (const ServiceError& e) {
      EXPECT_EQ(e.code(), Code::kInvalidArgument);
      EXPECT_NE(std::string(e.what()).find("options." + field), std::string::npos) << e.what();
    }
  };
  pb::JobOptions o;
  o.set_mesh_voxel_m(0.2);
  refused(o, "mesh_voxel_m");
  o = {};
  o.set_density_threshold(1e9);
  refused(o, "density_threshold");
  o = {};
  o.set_samples_per_batch(100);
  refused(o, "samples_per_batch");
  o = {};
  o.set_holdout_every(-5);
  refused(o, "holdout_every");
  o = {};
  o.set_downscale(65);
  refused(o, "downscale");
  o = {};
  o.set_downscale(store.getScan(scan_id, false).intrinsics().width() / 4);  // 4 pixels wide
  refused(o, "downscale");
  EXPECT_TRUE(scheduler.list(scan_id).empty());
  EXPECT_EQ(store.getScan(scan_id, false).state(), pb::SCAN_OPEN);
}

TEST_F(SchedulerTest, ZeroFieldsMeanTheServersDefaults) {
  FrameStore store(dir_, limits_);
  SchedulerOptions options;
  options.defaults.trainer.iterations = 123;
  JobScheduler scheduler(store, options);
  const recon::ReconstructOptions r = scheduler.resolve(pb::JobOptions{});
  EXPECT_EQ(r.trainer.iterations, 123);
  EXPECT_EQ(r.extraction.density_threshold, recon::ExtractionOptions{}.density_threshold);
  EXPECT_EQ(r.extraction.mesh_voxel_m, recon::ExtractionOptions{}.mesh_voxel_m);
  pb::JobOptions o;
  o.set_density_threshold(30);
  o.set_unobserved(pb::UNOBSERVED_FREE);
  o.set_no_pose_refinement(true);
  const recon::ReconstructOptions s = scheduler.resolve(o);
  EXPECT_EQ(s.extraction.density_threshold, 30);
  EXPECT_TRUE(s.extraction.unobserved_free);
  EXPECT_FALSE(s.trainer.refine_poses);
}

// The proto's comments state the server's defaults for users of other languages; they must be
// the defaults the server applies.
TEST_F(SchedulerTest, TheProtoCommentsStateTheDefaultsTheServerApplies) {
  std::ifstream in(std::string(NGPMPC_SOURCE_DIR) + "/proto/reconstruction.proto");
  ASSERT_TRUE(in);
  const std::regex field(R"(^\s*\w+ (\w+) = \d+;.*server default \(([^)]+)\))");
  int checked = 0;
  for (std::string line; std::getline(in, line);) {
    std::smatch m;
    if (!std::regex_search(line, m, field)) continue;
    const auto* p = findParameter(recon::extractionParameters(), m[1].str());
    ASSERT_NE(p, nullptr) << "a default is stated for " << m[1] << ", which is no parameter";
    EXPECT_EQ(m[2].str(), parameterText(*p, recon::ExtractionOptions{})) << line;
    ++checked;
  }
  EXPECT_GE(checked, 1);
}

TEST_F(SchedulerTest, AJobRunsToSuccessAndItsResultIsStored) {
  FrameStore store(dir_, limits_);
  JobScheduler scheduler(store, {});
  const std::string scan_id = scanWithFrames(store, 6);
  const pb::Job queued = scheduler.submit(scan_id, smallJob());
  EXPECT_EQ(store.getScan(scan_id, false).state(), pb::SCAN_FINISHED);
  EXPECT_TRUE(scheduler.hasActiveJob(scan_id));
  const pb::Job done = waitForEnd(scheduler, queued.job_id());
  ASSERT_EQ(done.state(), pb::JOB_SUCCEEDED) << done.error();
  EXPECT_EQ(done.iteration(), 20u);
  EXPECT_FALSE(scheduler.hasActiveJob(scan_id));
  const fs::path result = store.jobResultDir(done.job_id());
  for (const char* name : {"mesh.ply", "esdf.vdb", "esdf.esdf", "report.json"})
    EXPECT_TRUE(fs::is_regular_file(result / name)) << name;
  EXPECT_EQ(store.getJob(done.job_id()).state(), pb::JOB_SUCCEEDED);
}

TEST_F(SchedulerTest, AQueuedJobCancelsAtOnceAndAnEndedOneCannotBeCancelled) {
  FrameStore store(dir_, limits_);
  JobScheduler scheduler(store, {});
  const std::string first = scanWithFrames(store, 6), second = scanWithFrames(store, 6);
  pb::JobOptions slow = smallJob();
  slow.set_iterations(400);
  const pb::Job running = scheduler.submit(first, slow);
  const pb::Job queued = scheduler.submit(second, smallJob());
  EXPECT_EQ(scheduler.get(queued.job_id()).state(), pb::JOB_QUEUED);
  EXPECT_EQ(scheduler.cancel(queued.job_id()).state(), pb::JOB_CANCELLED);
  EXPECT_EQ(store.getJob(queued.job_id()).state(), pb::JOB_CANCELLED);
  EXPECT_EQ(codeOf([&] { scheduler.cancel(queued.job_id()); }), Code::kFailedPrecondition);
  scheduler.cancel(running.job_id());
  EXPECT_EQ(waitForEnd(scheduler, running.job_id()).state(), pb::JOB_CANCELLED);
}

TEST_F(SchedulerTest, AJobInterruptedByShutdownIsQueuedAgainForTheNextStart) {
  std::string job_id;
  {
    FrameStore store(dir_, limits_);
    JobScheduler scheduler(store, {});
    pb::JobOptions slow = smallJob();
    slow.set_iterations(100000);
    job_id = scheduler.submit(scanWithFrames(store, 6), slow).job_id();
    const auto until = std::chrono::steady_clock::now() + std::chrono::minutes(2);
    while (scheduler.get(job_id).state() != pb::JOB_RUNNING &&
           std::chrono::steady_clock::now() < until)
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    scheduler.shutdown(0);
    EXPECT_EQ(store.getJob(job_id).state(), pb::JOB_QUEUED);
  }
  FrameStore store(dir_, limits_);
  EXPECT_EQ(store.recovery().jobs, 1);
  EXPECT_EQ(store.getJob(job_id).state(), pb::JOB_QUEUED);
}

// A cancel after training (while the job is EXTRACTING) ends it CANCELLED, without results.
TEST_F(SchedulerTest, ACancelDuringTheExtractionEndsTheJobCancelled) {
  FrameStore store(dir_, limits_);
  JobScheduler scheduler(store, {});
  // EXTRACTING lasts from the last training step through the held-out PSNR, the density, the
  // extraction and the writing: long enough to be seen by a 2 ms poll.
  const std::string job_id = scheduler.submit(scanWithFrames(store, 6), smallJob()).job_id();
  const auto until = std::chrono::steady_clock::now() + std::chrono::minutes(3);
  while (scheduler.get(job_id).stage() != pb::STAGE_EXTRACTING &&
         std::chrono::steady_clock::now() < until)
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  ASSERT_EQ(scheduler.get(job_id).stage(), pb::STAGE_EXTRACTING);
  scheduler.cancel(job_id);
  const pb::Job done = waitForEnd(scheduler, job_id);
  EXPECT_EQ(done.state(), pb::JOB_CANCELLED) << done.error();
  EXPECT_FALSE(fs::exists(store.jobResultDir(job_id)));
}

// A job is refused before it starts when its estimated peak memory exceeds the limit, with both
// numbers; the estimate grows with the grids it asks for.
TEST_F(SchedulerTest, AJobOverTheMemoryLimitIsRefusedBeforeItStarts) {
  FrameStore store(dir_, limits_);
  SchedulerOptions options;
  options.max_job_memory_bytes = 512ull << 20;  // below the trainer alone
  JobScheduler scheduler(store, options);
  const std::string scan_id = scanWithFrames(store, 2);
  try {
    scheduler.submit(scan_id, smallJob());
    ADD_FAILURE() << "a job over the memory limit was queued";
  } catch (const ServiceError& e) {
    EXPECT_EQ(e.code(), Code::kResourceExhausted);
    EXPECT_NE(std::string(e.what()).find("the limit is 512 MiB (max_job_memory)"),
              std::string::npos)
        << e.what();
  }
  EXPECT_TRUE(scheduler.list(scan_id).empty());
  EXPECT_EQ(store.getScan(scan_id, false).state(), pb::SCAN_OPEN);
  // The 3 m box of a room-sized scan at the default 2 mm mesh voxel: tens of GiB.
  recon::ReconstructOptions o;
  const Eigen::AlignedBox3d room(Eigen::Vector3d(-1.5, -1.5, -1.5), Eigen::Vector3d(1.5, 1.5, 1.5));
  const recon::MemoryEstimate big = recon::estimateMemory(o, room, 50, 1080, 1920);
  EXPECT_GT(big.total(), 20ull << 30) << big.describe();
  o.extraction.mesh_voxel_m = 0.01;
  EXPECT_LT(recon::estimateMemory(o, room, 50, 1080, 1920).total(), 4ull << 30);
}

// DeleteScan against StartReconstruction on the same scan, from two threads at once: never both
// succeed (a job of a deleted scan, or a deleted scan under a job).
TEST_F(SchedulerTest, DeleteScanAndStartReconstructionNeverBothSucceed) {
  FrameStore store(dir_, limits_);
  JobScheduler scheduler(store, {});
  pb::JobOptions slow = smallJob();
  slow.set_iterations(100000);
  const pb::Job busy = scheduler.submit(scanWithFrames(store, 2), slow);  // holds the worker
  int both = 0, deleted = 0, started = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const std::string scan_id = scanWithFrames(store, 2);
    std::atomic<int> ready{0};
    Code delete_code = Code::kOk, start_code = Code::kOk;
    std::string job_id;
    std::thread del([&] {
      for (++ready; ready < 2;) {
      }
      delete_code = codeOf([&] { scheduler.deleteScan(scan_id); });
    });
    std::thread start([&] {
      for (++ready; ready < 2;) {
      }
      start_code = codeOf([&] { job_id = scheduler.submit(scan_id, smallJob()).job_id(); });
    });
    del.join();
    start.join();
    both += delete_code == Code::kOk && start_code == Code::kOk;
    deleted += delete_code == Code::kOk;
    started += start_code == Code::kOk;
    if (start_code == Code::kOk) {
      EXPECT_EQ(store.getScan(scan_id, false).scan_id(), scan_id);
      scheduler.cancel(job_id);
    }
  }
  EXPECT_EQ(both, 0);
  EXPECT_EQ(deleted + started, 200);
  scheduler.cancel(busy.job_id());
}

}  // namespace
}  // namespace ngpmpc::server
