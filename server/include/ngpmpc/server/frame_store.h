#pragma once
// The server's durable state: encoded frames as files under a data directory, scan and job
// metadata in SQLite (WAL, synchronous=FULL).
//
// A frame is acknowledged only after its file is written and synced under a temporary name,
// renamed into place, its directory synced, and its metadata row committed. Opening a store
// after a crash removes what was never acknowledged (temporary files, files without a row) and
// keeps everything that was.
//
// Space: an upload that would leave less free space than the floor (FrameLimits::min_free_bytes)
// or exceed the store's quota is refused with RESOURCE_EXHAUSTED before anything is written, and
// DATA/reserve (a few MiB of zeros) is given up when a DeleteScan finds the disk full, so that
// the delete can always commit and free space; it is written again once there is room.
//
// A data directory whose folders hold scans or jobs but that has no meta.sqlite, or whose
// meta.sqlite belongs to another application, is refused at open and left untouched.
//
// Layout:  DATA/meta.sqlite
//          DATA/reserve
//          DATA/scans/<scan-id>/frames/<index>.png|.jpg
//          DATA/scans/<scan-id>/transforms.json        (written when a job starts)
//          DATA/jobs/<job-id>/result/                  (mesh.ply, esdf.vdb, esdf.esdf, report.json,
//                                                       manifest.json: each file's size and CRC)

#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "ngpmpc/server/durable_file.h"
#include "ngpmpc/server/frame_validation.h"

struct sqlite3;

namespace ngpmpc::server {

struct PutFrameResult {
  pb::FrameAck::Result result = pb::FrameAck::STORED;
  uint32_t crc32 = 0;
  uint32_t frames_stored = 0;
};

/// What opening the store found and repaired.
struct RecoveryReport {
  int scans = 0, frames = 0, jobs = 0;
  int orphan_files_removed = 0;  ///< written but never acknowledged
  int missing_frames = 0;        ///< rows whose file was gone (dropped; the client re-sends)
  std::vector<std::string> damaged_results;   ///< SUCCEEDED jobs whose result files were gone
  std::vector<std::string> interrupted_jobs;  ///< were running when the server stopped
};

class FrameStore {
 public:
  FrameStore(const std::filesystem::path& data_dir, const FrameLimits& limits);
  ~FrameStore();
  FrameStore(const FrameStore&) = delete;
  FrameStore& operator=(const FrameStore&) = delete;

  const RecoveryReport& recovery() const { return recovery_; }
  const FrameLimits& limits() const { return limits_; }
  const std::filesystem::path& dataDir() const { return dir_; }

  /// Every method below throws ServiceError with the client's status on a bad request and
  /// changes nothing then.
  pb::Scan createScan(const pb::CreateScanRequest& request);
  pb::Scan getScan(std::string_view scan_id, bool with_frames) const;
  std::vector<pb::Scan> listScans() const;
  /// Scans held (what max_scans limits).
  uint64_t scanCount() const;
  /// Removes the scan's rows, frames and its jobs' results (callers check no job is active).
  /// Works on a full disk (the reserve is given up for the metadata's commit).
  void deleteScan(std::string_view scan_id);

  /// Encoded frame bytes stored, over all scans.
  uint64_t storedBytes() const;
  /// Free bytes on the data directory's file system (excluding the reserve).
  uint64_t freeBytes() const;

  /// Validates and stores one frame (durable when this returns).
  PutFrameResult putFrame(const pb::FrameHeader& header, std::string_view bytes);

  /// Finishes the scan (no more frames) and records a queued job, in one transaction.
  pb::Job createJob(std::string_view scan_id, const pb::JobOptions& options);
  void saveJob(const pb::Job& job);
  std::optional<pb::Job> findJob(std::string_view job_id) const;
  pb::Job getJob(std::string_view job_id) const;  ///< NOT_FOUND when absent
  /// Jobs in creation order (of one scan, or all when scan_id is empty).
  std::vector<pb::Job> listJobs(std::string_view scan_id = {}) const;

  /// Writes DATA/scans/<id>/transforms.json for the stored frames and returns its path.
  std::filesystem::path writeDataset(std::string_view scan_id) const;
  std::filesystem::path jobResultDir(std::string_view job_id) const;

  /// Writes `dir`/manifest.json with the size and CRC-32 of every other file in `dir` (called on
  /// a finished job's results before they are synced and renamed into place).
  static void writeResultManifest(const std::filesystem::path& dir);
  /// One file of a SUCCEEDED job's results, checked against its manifest: DATA_LOSS when it is
  /// missing, truncated or altered since it was written.
  std::string readResult(std::string_view job_id, const std::string& name) const;

 private:
  struct ScanRow;
  std::optional<ScanRow> scanRow(std::string_view scan_id) const;
  std::filesystem::path framePath(std::string_view scan_id, uint32_t index,
                                  pb::ImageEncoding encoding) const;
  std::shared_ptr<std::mutex> scanLock(const std::string& scan_id);
  void recover();
  void openDatabase();
  /// RESOURCE_EXHAUSTED unless `bytes` more fit under the quota and above the free-space floor.
  void checkSpace(uint64_t bytes, const std::string& what) const;  // with db_mutex_ held
  uint64_t countScans() const;                                     // with db_mutex_ held
  void restoreReserve();

  std::filesystem::path dir_;
  FrameLimits limits_;
  sqlite3* db_ = nullptr;
  mutable std::mutex db_mutex_;  ///< one connection, one user at a time
  std::mutex locks_mutex_;
  std::map<std::string, std::shared_ptr<std::mutex>> scan_locks_;
  RecoveryReport recovery_;
  uint64_t stored_bytes_ = 0;  ///< with db_mutex_ held
};

}  // namespace ngpmpc::server
