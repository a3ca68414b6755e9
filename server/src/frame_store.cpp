#include "ngpmpc/server/frame_store.h"

#include <fcntl.h>
#include <sqlite3.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <spdlog/spdlog.h>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <fstream>
#include <set>

#include <nlohmann/json.hpp>

#include "ngpmpc/common/transforms_json.h"
#include "ngpmpc/server/sqlite_db.h"

namespace ngpmpc::server {

namespace fs = std::filesystem;

struct FrameStore::ScanRow {
  pb::Scan scan;  // without frames
  CameraIntrinsics intrinsics;
};

namespace {

int64_t nowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

[[noreturn]] void internal(const std::string& what) { throw ServiceError(Code::kInternal, what); }

template <typename Message>
std::string serialized(const Message& m) {
  std::string s;
  if (!m.SerializeToString(&s)) internal("metadata: cannot serialise a record");
  return s;
}
template <typename Message>
Message parsed(const std::string& bytes) {
  Message m;
  if (!m.ParseFromString(bytes)) internal("metadata: a stored record does not parse");
  return m;
}

const char* extensionOf(pb::ImageEncoding e) { return e == pb::JPEG ? ".jpg" : ".png"; }

}  // namespace

namespace {

constexpr int kApplicationId = 0x4e47504d;  // "NGPM": this file is an ngpmpc store
constexpr uint64_t kMaxReserveBytes = 4u << 20;
constexpr uint64_t kMetadataMarginBytes = 64u << 10;  // rows and WAL pages of one frame

struct DiskSpace {
  uint64_t free = 0, total = 0;
};
DiskSpace diskSpace(const fs::path& dir) {
  struct statvfs v {};
  if (::statvfs(dir.c_str(), &v) != 0)
    internal("store: statvfs " + dir.string() + ": " + std::strerror(errno));
  return {uint64_t(v.f_bavail) * v.f_frsize, uint64_t(v.f_blocks) * v.f_frsize};
}

uint64_t reserveBytes(const DiskSpace& d) { return std::min(kMaxReserveBytes, d.total / 16); }

// The manifest of a result folder: {"files": {name: {"bytes": N, "crc32": C}}}.
nlohmann::json readManifest(const fs::path& dir) {
  std::ifstream in(dir / "manifest.json");
  if (!in) return nullptr;
  try {
    return nlohmann::json::parse(in);
  } catch (const std::exception&) {
    return nlohmann::json::object();
  }
}

// Why the result folder cannot be served ("" when its files are all there at their sizes).
std::string resultDamage(const fs::path& dir) {
  const nlohmann::json manifest = readManifest(dir);
  std::error_code ec;
  if (manifest.is_null()) {  // written before manifests existed: the files must be there
    for (const char* name : {"mesh.ply", "esdf.esdf", "esdf.vdb", "report.json"})
      if (!fs::is_regular_file(dir / name, ec)) return std::string(name) + " is missing";
    return "";
  }
  if (!manifest.contains("files") || !manifest["files"].is_object() || manifest["files"].empty())
    return "manifest.json is unreadable";
  for (const auto& [name, entry] : manifest["files"].items()) {
    const uintmax_t size = fs::file_size(dir / name, ec);
    if (ec) return name + " is missing";
    if (size != entry.value("bytes", uint64_t(0)))
      return name + " is " + std::to_string(size) + " bytes, written as " +
             std::to_string(entry.value("bytes", uint64_t(0)));
  }
  return "";
}

int entriesIn(const fs::path& dir) {
  int n = 0;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) ++n;
  return n;
}

}  // namespace

FrameStore::FrameStore(const fs::path& data_dir, const FrameLimits& limits)
    : dir_(data_dir), limits_(limits) {
  if (const std::string e = limits.validate(); !e.empty())
    throw std::invalid_argument("limits: " + e);
  const fs::path db_path = dir_ / "meta.sqlite";
  // Folders of scans or jobs without their database: restoring the database (or moving the
  // folders away) is the operator's call; creating an empty one would delete them all.
  if (!fs::exists(db_path)) {
    const int scans = entriesIn(dir_ / "scans"), jobs = entriesIn(dir_ / "jobs");
    if (scans + jobs > 0)
      throw std::runtime_error("data directory " + dir_.string() + ": holds " +
                               std::to_string(scans) + " scan and " + std::to_string(jobs) +
                               " job folders but no meta.sqlite; refusing to start so that "
                               "nothing is deleted (restore meta.sqlite, or move the folders "
                               "away to start an empty store)");
  }
  std::error_code ec;
  fs::create_directories(dir_ / "scans", ec);
  fs::create_directories(dir_ / "jobs", ec);
  if (!fs::is_directory(dir_ / "scans") || !fs::is_directory(dir_ / "jobs"))
    throw std::runtime_error("data directory " + dir_.string() + ": cannot create (" +
                             ec.message() + ")");
  openDatabase();
  recover();
  restoreReserve();
}

void FrameStore::openDatabase() {
  const fs::path db_path = dir_ / "meta.sqlite";
  if (sqlite3_open_v2(db_path.c_str(), &db_,
                      SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                      nullptr) != SQLITE_OK) {
    const std::string message = db_ ? sqlite3_errmsg(db_) : "out of memory";
    sqlite3_close(db_);
    db_ = nullptr;
    throw std::runtime_error(db_path.string() + ": " + message);
  }
  try {
    sqlite3_busy_timeout(db_, 5000);
    // Whose file is this? An ngpmpc store carries its application id; one written before the id
    // existed has exactly the store's tables; an empty file is new. Anything else is refused.
    int64_t application_id = 0;
    std::set<std::string> tables;
    {
      Stmt s(db_, "PRAGMA application_id");
      if (s.step()) application_id = s.integer(0);
      Stmt t(db_, "SELECT name FROM sqlite_master WHERE type = 'table'");
      while (t.step()) tables.insert(t.text(0));
    }
    tables.erase("sqlite_sequence");
    const std::set<std::string> ours = {"scans", "frames", "jobs"};
    if (application_id != 0 && application_id != kApplicationId)
      throw std::runtime_error("application_id " + std::to_string(application_id) +
                               " is not an ngpmpc store's");
    if (application_id == 0 && !tables.empty() && tables != ours)
      throw std::runtime_error("its tables are not an ngpmpc store's");
    exec(db_, "PRAGMA journal_mode=WAL");
    exec(db_, "PRAGMA synchronous=FULL");
    // A small write-ahead log: its pages need room on the disk before a commit can succeed.
    exec(db_, "PRAGMA wal_autocheckpoint=128");
    exec(db_, "PRAGMA journal_size_limit=1048576");
    exec(db_,
         "CREATE TABLE IF NOT EXISTS scans(id TEXT PRIMARY KEY, record BLOB NOT NULL);"
         "CREATE TABLE IF NOT EXISTS frames(scan_id TEXT NOT NULL, idx INTEGER NOT NULL,"
         " encoding INTEGER NOT NULL, size INTEGER NOT NULL, crc INTEGER NOT NULL,"
         " header BLOB NOT NULL, PRIMARY KEY(scan_id, idx));"
         "CREATE TABLE IF NOT EXISTS jobs(seq INTEGER PRIMARY KEY AUTOINCREMENT,"
         " id TEXT UNIQUE NOT NULL, scan_id TEXT NOT NULL, record BLOB NOT NULL);");
    if (application_id == 0)
      exec(db_, ("PRAGMA application_id=" + std::to_string(kApplicationId)).c_str());
  } catch (const std::exception& e) {
    sqlite3_close(db_);
    db_ = nullptr;
    throw std::runtime_error(db_path.string() +
                             ": not this server's metadata database; refusing to start and "
                             "touching nothing (" +
                             e.what() + ")");
  }
}

void FrameStore::restoreReserve() {
  const fs::path reserve = dir_ / "reserve";
  const uint64_t want = reserveBytes(diskSpace(dir_));
  std::error_code ec;
  if (fs::exists(reserve, ec) && fs::file_size(reserve, ec) == want) return;
  try {
    writeFileDurably(reserve, std::string(want, '\0'));
  } catch (const ServiceError& e) {
    spdlog::warn("event=store_reserve_missing reason=\"{}\"", e.what());
  }
}

uint64_t FrameStore::freeBytes() const { return diskSpace(dir_).free; }

uint64_t FrameStore::storedBytes() const {
  std::lock_guard lock(db_mutex_);
  return stored_bytes_;
}

void FrameStore::checkSpace(uint64_t bytes, const std::string& what) const {
  if (limits_.max_store_bytes != 0 && stored_bytes_ + bytes > limits_.max_store_bytes)
    throw ServiceError(Code::kResourceExhausted,
                       what + ": the store would hold " + std::to_string(stored_bytes_ + bytes) +
                           " bytes, its quota is " + std::to_string(limits_.max_store_bytes) +
                           " (max_store_bytes); delete scans to make room");
  const DiskSpace d = diskSpace(dir_);
  const uint64_t floor = std::min(limits_.min_free_bytes, d.total / 20);
  const uint64_t need = bytes + kMetadataMarginBytes + floor;
  if (d.free < need)
    throw ServiceError(Code::kResourceExhausted,
                       what + ": " + std::to_string(d.free) +
                           " bytes are free on the data directory's disk; storing " +
                           std::to_string(bytes) + " bytes must leave " + std::to_string(floor) +
                           " free (min_free_bytes); delete scans to make room");
}

FrameStore::~FrameStore() { sqlite3_close(db_); }

void FrameStore::recover() {
  std::lock_guard lock(db_mutex_);
  // Frames: a file without a row was never acknowledged; a row without its file cannot be
  // served and is dropped so that the client's resume sends the frame again.
  std::map<std::string, std::set<std::string>> expected;  // scan -> file names
  {
    Stmt s(db_, "SELECT scan_id, idx, encoding FROM frames");
    while (s.step())
      expected[s.text(0)].insert(
          framePath(s.text(0), uint32_t(s.integer(1)), pb::ImageEncoding(s.integer(2)))
              .filename()
              .string());
  }
  std::vector<std::pair<std::string, uint32_t>> missing;
  {
    // A file of another size than its row (a write the disk lost) is as good as missing.
    Stmt s(db_, "SELECT scan_id, idx, encoding, size FROM frames");
    while (s.step()) {
      const uint32_t idx = uint32_t(s.integer(1));
      std::error_code ec;
      const uintmax_t size =
          fs::file_size(framePath(s.text(0), idx, pb::ImageEncoding(s.integer(2))), ec);
      if (ec || size != uintmax_t(s.integer(3))) missing.emplace_back(s.text(0), idx);
      ++recovery_.frames;
    }
  }
  std::set<std::string> scans;
  {
    Stmt s(db_, "SELECT id FROM scans");
    while (s.step()) scans.insert(s.text(0));
  }
  recovery_.scans = int(scans.size());
  for (const auto& entry : fs::directory_iterator(dir_ / "scans")) {
    const std::string id = entry.path().filename().string();
    if (!scans.count(id)) {  // created on disk, never committed
      fs::remove_all(entry.path());
      continue;
    }
    const fs::path frames = entry.path() / "frames";
    if (!fs::is_directory(frames)) continue;
    for (const auto& f : fs::directory_iterator(frames))
      if (!expected[id].count(f.path().filename().string())) {
        fs::remove(f.path());
        ++recovery_.orphan_files_removed;
      }
  }
  for (const auto& [scan, idx] : missing) {
    spdlog::error(
        "store: frame {} of {} lost its file or its size; dropped so that it is sent again", idx,
        scan);
    Stmt(db_, "DELETE FROM frames WHERE scan_id = ? AND idx = ?").bind(1, scan).bind(2, idx).run();
    ++recovery_.missing_frames;
  }
  // Recount every scan from its rows (a crash cannot leave them apart, but a dropped row can).
  for (const std::string& id : scans) {
    Stmt s(db_, "SELECT record FROM scans WHERE id = ?");
    s.bind(1, id);
    if (!s.step()) continue;
    pb::Scan scan = parsed<pb::Scan>(s.bytes(0));
    Stmt c(db_, "SELECT COUNT(*), COALESCE(SUM(size), 0) FROM frames WHERE scan_id = ?");
    c.bind(1, id);
    c.step();
    if (scan.frame_count() != uint32_t(c.integer(0)) ||
        scan.total_bytes() != uint64_t(c.integer(1))) {
      scan.set_frame_count(uint32_t(c.integer(0)));
      scan.set_total_bytes(uint64_t(c.integer(1)));
      Stmt(db_, "UPDATE scans SET record = ? WHERE id = ?")
          .blob(1, serialized(scan))
          .bind(2, id)
          .run();
    }
  }
  // Jobs: results of finished jobs stay; partial output of unfinished ones goes.
  std::set<std::string> jobs;
  std::vector<std::pair<pb::Job, std::string>> damaged;
  {
    Stmt s(db_, "SELECT id, record FROM jobs");
    while (s.step()) {
      const pb::Job job = parsed<pb::Job>(s.bytes(1));
      jobs.insert(job.job_id());
      if (job.state() == pb::JOB_RUNNING) recovery_.interrupted_jobs.push_back(job.job_id());
      if (job.state() != pb::JOB_SUCCEEDED)
        fs::remove_all(jobResultDir(job.job_id()).parent_path());
      else if (const std::string damage = resultDamage(jobResultDir(job.job_id())); !damage.empty())
        damaged.emplace_back(job, damage);
    }
  }
  // A SUCCEEDED job whose files are gone (a lost disk write, a hand edit) cannot be served: it
  // is failed with the reason, so that a client sees why and starts it again.
  for (auto& [job, damage] : damaged) {
    spdlog::error("store: job {} results are damaged ({}); marked FAILED", job.job_id(), damage);
    job.set_state(pb::JOB_FAILED);
    job.set_error("its results were damaged when the server started (" + damage +
                  "); start the reconstruction again");
    Stmt(db_, "UPDATE jobs SET record = ? WHERE id = ?")
        .blob(1, serialized(job))
        .bind(2, job.job_id())
        .run();
    recovery_.damaged_results.push_back(job.job_id());
  }
  {
    Stmt s(db_, "SELECT COALESCE(SUM(size), 0) FROM frames");
    s.step();
    stored_bytes_ = uint64_t(s.integer(0));
  }
  recovery_.jobs = int(jobs.size());
  for (const auto& entry : fs::directory_iterator(dir_ / "jobs"))
    if (!jobs.count(entry.path().filename().string())) fs::remove_all(entry.path());
}

std::optional<FrameStore::ScanRow> FrameStore::scanRow(std::string_view scan_id) const {
  if (!isWellFormedId(scan_id, "scan")) return std::nullopt;
  std::lock_guard lock(db_mutex_);
  Stmt s(db_, "SELECT record FROM scans WHERE id = ?");
  s.bind(1, scan_id);
  if (!s.step()) return std::nullopt;
  ScanRow row;
  row.scan = parsed<pb::Scan>(s.bytes(0));
  row.intrinsics = checkIntrinsics(row.scan.intrinsics(), FrameLimits{});
  return row;
}

namespace {
[[noreturn]] void scanNotFound(std::string_view scan_id) {
  throw ServiceError(Code::kNotFound,
                     "scan_id: no scan '" + std::string(scan_id.substr(0, 64)) + "'");
}
}  // namespace

fs::path FrameStore::framePath(std::string_view scan_id, uint32_t index,
                               pb::ImageEncoding encoding) const {
  char name[32];
  std::snprintf(name, sizeof name, "%06u%s", index, extensionOf(encoding));
  return dir_ / "scans" / std::string(scan_id) / "frames" / name;
}

std::shared_ptr<std::mutex> FrameStore::scanLock(const std::string& scan_id) {
  std::lock_guard lock(locks_mutex_);
  auto& m = scan_locks_[scan_id];
  if (!m) m = std::make_shared<std::mutex>();
  return m;
}

pb::Scan FrameStore::createScan(const pb::CreateScanRequest& r) {
  checkCreateScan(r, limits_);
  pb::Scan scan;
  scan.set_scan_id(newId("scan"));
  scan.set_state(pb::SCAN_OPEN);
  *scan.mutable_intrinsics() = r.intrinsics();
  *scan.mutable_workspace() = r.workspace();
  scan.set_frame_id(r.frame_id().empty() ? "base" : r.frame_id());
  scan.set_label(r.label());
  scan.set_created_unix_ms(nowUnixMs());
  std::lock_guard lock(db_mutex_);
  if (const uint64_t held = countScans(); held >= limits_.max_scans)
    throw ServiceError(Code::kResourceExhausted, "scans: the store holds " + std::to_string(held) +
                                                     " scans, the limit is " +
                                                     std::to_string(limits_.max_scans) +
                                                     " (max_scans); delete scans to make room");
  checkSpace(0, "scan");
  const fs::path frames = dir_ / "scans" / scan.scan_id() / "frames";
  std::error_code ec;
  fs::create_directories(frames, ec);
  if (ec) internal("store: create " + frames.string() + ": " + ec.message());
  syncDirectory(frames.parent_path());
  syncDirectory(dir_ / "scans");
  Stmt(db_, "INSERT INTO scans(id, record) VALUES(?, ?)")
      .bind(1, scan.scan_id())
      .blob(2, serialized(scan))
      .run();
  return scan;
}

pb::Scan FrameStore::getScan(std::string_view scan_id, bool with_frames) const {
  std::optional<ScanRow> row = scanRow(scan_id);
  if (!row) scanNotFound(scan_id);
  if (with_frames) {
    std::lock_guard lock(db_mutex_);
    Stmt s(db_, "SELECT idx, size, crc FROM frames WHERE scan_id = ? ORDER BY idx");
    s.bind(1, scan_id);
    while (s.step()) {
      pb::StoredFrame* f = row->scan.add_frames();
      f->set_frame_index(uint32_t(s.integer(0)));
      f->set_size_bytes(uint64_t(s.integer(1)));
      f->set_crc32(uint32_t(s.integer(2)));
    }
  }
  return row->scan;
}

uint64_t FrameStore::countScans() const {
  Stmt count(db_, "SELECT COUNT(*) FROM scans");
  count.step();
  return uint64_t(count.integer(0));
}

uint64_t FrameStore::scanCount() const {
  std::lock_guard lock(db_mutex_);
  return countScans();
}

std::vector<pb::Scan> FrameStore::listScans() const {
  std::lock_guard lock(db_mutex_);
  std::vector<pb::Scan> scans;
  Stmt s(db_, "SELECT record FROM scans ORDER BY rowid");
  while (s.step()) scans.push_back(parsed<pb::Scan>(s.bytes(0)));
  return scans;
}

void FrameStore::deleteScan(std::string_view scan_id) {
  if (!scanRow(scan_id)) scanNotFound(scan_id);
  const std::shared_ptr<std::mutex> scan_mutex = scanLock(std::string(scan_id));
  std::lock_guard scan_lock(*scan_mutex);
  std::vector<std::string> jobs;
  {
    std::lock_guard lock(db_mutex_);
    {
      Stmt s(db_, "SELECT id FROM jobs WHERE scan_id = ?");
      s.bind(1, scan_id);
      while (s.step()) jobs.push_back(s.text(0));
    }
    uint64_t bytes = 0;
    {
      Stmt s(db_, "SELECT COALESCE(SUM(size), 0) FROM frames WHERE scan_id = ?");
      s.bind(1, scan_id);
      s.step();
      bytes = uint64_t(s.integer(0));
    }
    const auto remove_rows = [&] {
      Transaction tx(db_);
      Stmt(db_, "DELETE FROM frames WHERE scan_id = ?").bind(1, scan_id).run();
      Stmt(db_, "DELETE FROM jobs WHERE scan_id = ?").bind(1, scan_id).run();
      Stmt(db_, "DELETE FROM scans WHERE id = ?").bind(1, scan_id).run();
      tx.commit();
    };
    try {
      remove_rows();
    } catch (const ServiceError& e) {
      if (e.code() != Code::kResourceExhausted) throw;
      // The disk is full: give up the reserve so that the commit has room, and try once more.
      spdlog::warn("event=store_reserve_released reason=\"{}\"", e.what());
      std::error_code ec;
      fs::remove(dir_ / "reserve", ec);
      remove_rows();
    }
    stored_bytes_ -= std::min(stored_bytes_, bytes);
  }
  // Rows first: a crash between the two leaves files that the next open removes.
  std::error_code ec;
  fs::remove_all(dir_ / "scans" / std::string(scan_id), ec);
  for (const std::string& job : jobs) fs::remove_all(dir_ / "jobs" / job, ec);
  restoreReserve();
}

PutFrameResult FrameStore::putFrame(const pb::FrameHeader& h, std::string_view bytes) {
  checkFrameHeader(h, limits_);
  std::optional<ScanRow> row = scanRow(h.scan_id());
  if (!row) scanNotFound(h.scan_id());
  checkFrame(h, bytes, row->intrinsics, limits_);
  const uint32_t crc = crc32Of(bytes);

  const std::shared_ptr<std::mutex> scan_mutex = scanLock(h.scan_id());
  std::lock_guard scan_lock(*scan_mutex);
  row = scanRow(h.scan_id());  // again, under the scan's lock
  if (!row) scanNotFound(h.scan_id());
  pb::FrameHeader stored_header = h;
  stored_header.set_size_bytes(bytes.size());
  {
    std::lock_guard lock(db_mutex_);
    Stmt s(db_, "SELECT size, crc, header FROM frames WHERE scan_id = ? AND idx = ?");
    s.bind(1, h.scan_id()).bind(2, h.frame_index());
    if (s.step()) {
      const pb::FrameHeader old = parsed<pb::FrameHeader>(s.bytes(2));
      const bool same_pose = [&] {
        for (int i = 0; i < 16; ++i)
          if (old.camera_to_base(i) != h.camera_to_base(i)) return false;
        return true;
      }();
      bool same = uint64_t(s.integer(0)) == bytes.size() && uint32_t(s.integer(1)) == crc &&
                  same_pose && old.encoding() == h.encoding() &&
                  old.timestamp_ns() == h.timestamp_ns();
      if (same) same = readAll(framePath(h.scan_id(), h.frame_index(), h.encoding())) == bytes;
      if (!same)
        throw ServiceError(Code::kAlreadyExists,
                           "frame_index: " + std::to_string(h.frame_index()) +
                               " is already stored with other content (stored crc32 " +
                               std::to_string(uint32_t(s.integer(1))) + ", sent " +
                               std::to_string(crc) + ")");
      return {pb::FrameAck::ALREADY_STORED, crc, row->scan.frame_count()};
    }
  }
  if (row->scan.state() != pb::SCAN_OPEN)
    throw ServiceError(Code::kFailedPrecondition,
                       "scan_id: " + h.scan_id() +
                           " is finished (a reconstruction was started); "
                           "it takes no more frames");
  if (row->scan.frame_count() + 1 > limits_.max_frames_per_scan)
    throw ServiceError(Code::kResourceExhausted,
                       "frames: the scan holds " + std::to_string(row->scan.frame_count()) +
                           " frames, the limit is " + std::to_string(limits_.max_frames_per_scan));
  if (row->scan.total_bytes() + bytes.size() > limits_.max_scan_bytes)
    throw ServiceError(Code::kResourceExhausted,
                       "bytes: the scan would hold " +
                           std::to_string(row->scan.total_bytes() + bytes.size()) +
                           " bytes, the limit is " + std::to_string(limits_.max_scan_bytes));

  {
    std::lock_guard lock(db_mutex_);
    checkSpace(bytes.size(), "frame " + std::to_string(h.frame_index()));
  }
  const fs::path path = framePath(h.scan_id(), h.frame_index(), h.encoding());
  writeFileDurably(path, bytes);
  pb::Scan scan = row->scan;
  scan.set_frame_count(scan.frame_count() + 1);
  scan.set_total_bytes(scan.total_bytes() + bytes.size());
  try {
    std::lock_guard lock(db_mutex_);
    Transaction tx(db_);
    Stmt(db_,
         "INSERT INTO frames(scan_id, idx, encoding, size, crc, header)"
         " VALUES(?, ?, ?, ?, ?, ?)")
        .bind(1, h.scan_id())
        .bind(2, h.frame_index())
        .bind(3, int64_t(h.encoding()))
        .bind(4, int64_t(bytes.size()))
        .bind(5, int64_t(crc))
        .blob(6, serialized(stored_header))
        .run();
    Stmt(db_, "UPDATE scans SET record = ? WHERE id = ?")
        .blob(1, serialized(scan))
        .bind(2, h.scan_id())
        .run();
    tx.commit();
    stored_bytes_ += bytes.size();
  } catch (...) {
    // Not acknowledged: the file goes too (the next open would remove it as an orphan).
    std::error_code ec;
    fs::remove(path, ec);
    throw;
  }
  return {pb::FrameAck::STORED, crc, scan.frame_count()};
}

pb::Job FrameStore::createJob(std::string_view scan_id, const pb::JobOptions& options) {
  std::optional<ScanRow> row = scanRow(scan_id);
  if (!row) scanNotFound(scan_id);
  const std::shared_ptr<std::mutex> scan_mutex = scanLock(std::string(scan_id));
  std::lock_guard scan_lock(*scan_mutex);
  row = scanRow(scan_id);
  if (!row) scanNotFound(scan_id);
  if (row->scan.frame_count() < 2)
    throw ServiceError(Code::kFailedPrecondition, "scan_id: " + std::string(scan_id) + " holds " +
                                                      std::to_string(row->scan.frame_count()) +
                                                      " frames; a reconstruction needs at least 2");
  pb::Job job;
  job.set_job_id(newId("job"));
  job.set_scan_id(std::string(scan_id));
  job.set_state(pb::JOB_QUEUED);
  job.set_stage(pb::STAGE_WAITING);
  *job.mutable_options() = options;
  job.set_iterations_total(options.iterations());
  job.set_eta_s(-1);
  job.set_created_unix_ms(nowUnixMs());
  pb::Scan scan = row->scan;
  scan.set_state(pb::SCAN_FINISHED);
  std::lock_guard lock(db_mutex_);
  Transaction tx(db_);
  Stmt(db_, "UPDATE scans SET record = ? WHERE id = ?")
      .blob(1, serialized(scan))
      .bind(2, scan_id)
      .run();
  Stmt(db_, "INSERT INTO jobs(id, scan_id, record) VALUES(?, ?, ?)")
      .bind(1, job.job_id())
      .bind(2, scan_id)
      .blob(3, serialized(job))
      .run();
  tx.commit();
  return job;
}

void FrameStore::saveJob(const pb::Job& job) {
  std::lock_guard lock(db_mutex_);
  Stmt(db_, "UPDATE jobs SET record = ? WHERE id = ?")
      .blob(1, serialized(job))
      .bind(2, job.job_id())
      .run();
}

std::optional<pb::Job> FrameStore::findJob(std::string_view job_id) const {
  if (!isWellFormedId(job_id, "job")) return std::nullopt;
  std::lock_guard lock(db_mutex_);
  Stmt s(db_, "SELECT record FROM jobs WHERE id = ?");
  s.bind(1, job_id);
  if (!s.step()) return std::nullopt;
  return parsed<pb::Job>(s.bytes(0));
}

pb::Job FrameStore::getJob(std::string_view job_id) const {
  std::optional<pb::Job> job = findJob(job_id);
  if (!job)
    throw ServiceError(Code::kNotFound,
                       "job_id: no job '" + std::string(job_id.substr(0, 64)) + "'");
  return *job;
}

std::vector<pb::Job> FrameStore::listJobs(std::string_view scan_id) const {
  std::lock_guard lock(db_mutex_);
  std::vector<pb::Job> jobs;
  Stmt s(db_, scan_id.empty() ? "SELECT record FROM jobs ORDER BY seq"
                              : "SELECT record FROM jobs WHERE scan_id = ? ORDER BY seq");
  if (!scan_id.empty()) s.bind(1, scan_id);
  while (s.step()) jobs.push_back(parsed<pb::Job>(s.bytes(0)));
  return jobs;
}

fs::path FrameStore::writeDataset(std::string_view scan_id) const {
  std::optional<ScanRow> row = scanRow(scan_id);
  if (!row) scanNotFound(scan_id);
  ScanDataset d;
  d.intrinsics = row->intrinsics;
  {
    std::lock_guard lock(db_mutex_);
    Stmt s(db_, "SELECT idx, encoding, header FROM frames WHERE scan_id = ? ORDER BY idx");
    s.bind(1, scan_id);
    while (s.step()) {
      const pb::FrameHeader h = parsed<pb::FrameHeader>(s.bytes(2));
      ScanFrame f;
      f.file_path =
          "frames/" + framePath(scan_id, uint32_t(s.integer(0)), pb::ImageEncoding(s.integer(1)))
                          .filename()
                          .string();
      Eigen::Matrix4d T;
      for (int i = 0; i < 16; ++i) T(i / 4, i % 4) = h.camera_to_base(i);
      f.T_base_camera.matrix() = T;
      d.frames.push_back(f);
    }
  }
  const pb::Box& w = row->scan.workspace();
  d.extra = {{"frame", row->scan.frame_id()},
             {"scan_id", row->scan.scan_id()},
             {"units", "metres"},
             {"workspace",
              {{"min", {w.min().x(), w.min().y(), w.min().z()}},
               {"max", {w.max().x(), w.max().y(), w.max().z()}}}}};
  const fs::path path = dir_ / "scans" / std::string(scan_id) / "transforms.json";
  writeTransformsJson(path, d);
  return path;
}

fs::path FrameStore::jobResultDir(std::string_view job_id) const {
  return dir_ / "jobs" / std::string(job_id) / "result";
}

void FrameStore::writeResultManifest(const fs::path& dir) {
  nlohmann::json files = nlohmann::json::object();
  for (const auto& entry : fs::directory_iterator(dir)) {
    const std::string name = entry.path().filename().string();
    if (!entry.is_regular_file() || name == "manifest.json") continue;
    const std::string bytes = readAll(entry.path());
    files[name] = {{"bytes", bytes.size()}, {"crc32", crc32Of(bytes)}};
  }
  writeFileDurably(
      dir / "manifest.json",
      nlohmann::json{{"format", "ngpmpc-result-manifest/1"}, {"files", files}}.dump(2));
}

std::string FrameStore::readResult(std::string_view job_id, const std::string& name) const {
  const fs::path dir = jobResultDir(job_id);
  std::error_code ec;
  if (!fs::is_regular_file(dir / name, ec))
    throw ServiceError(Code::kDataLoss, "result: " + name + " of job " + std::string(job_id) +
                                            " is missing from the store");
  const std::string bytes = readAll(dir / name);
  const nlohmann::json manifest = readManifest(dir);
  if (manifest.is_null()) return bytes;  // a result written before manifests existed
  const nlohmann::json* entry = nullptr;
  if (manifest.contains("files") && manifest["files"].contains(name))
    entry = &manifest["files"][name];
  if (!entry)
    throw ServiceError(Code::kDataLoss, "result: " + name + " of job " + std::string(job_id) +
                                            " is not in its manifest");
  const uint64_t size = entry->value("bytes", uint64_t(0));
  const uint32_t crc = entry->value("crc32", uint32_t(0));
  if (bytes.size() != size || crc32Of(bytes) != crc)
    throw ServiceError(Code::kDataLoss,
                       "result: " + name + " of job " + std::string(job_id) + " is " +
                           std::to_string(bytes.size()) + " bytes with crc32 " +
                           std::to_string(crc32Of(bytes)) + ", but was written as " +
                           std::to_string(size) + " bytes with crc32 " + std::to_string(crc) +
                           "; the stored result is damaged (start the reconstruction again)");
  return bytes;
}

}  // namespace ngpmpc::server
