#pragma once
// Reconstruction jobs: a queue in creation order, a bounded pool of workers (each runs one job
// through `recon::reconstruct`), cancellation that takes effect at the next training step, and a
// shutdown that lets running jobs finish within a grace period and otherwise puts them back in
// the queue for the next start.

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <map>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "ngpmpc/recon/reconstruct.h"
#include "ngpmpc/server/frame_store.h"

namespace ngpmpc::server {

struct SchedulerOptions {
  int workers = 1;                     ///< jobs trained at once (one uses every core through TBB)
  int max_attempts = 2;                ///< runs of one job (a crash during a run costs one)
  recon::ReconstructOptions defaults;  ///< what a job's zero fields mean
  uint64_t max_esdf_values = 64ull << 20;  ///< dense grid size a job may ask for
  int max_queued_jobs = 64;                ///< jobs waiting at once (more: RESOURCE_EXHAUSTED)
  /// A job whose estimated peak memory (recon::estimateMemory) exceeds this is refused with
  /// RESOURCE_EXHAUSTED naming both numbers. 0: half of this machine's physical memory.
  uint64_t max_job_memory_bytes = 0;
};

class JobScheduler {
 public:
  /// Recovers the store's jobs (re-queues interrupted ones or fails them after max_attempts)
  /// and starts the workers.
  JobScheduler(FrameStore& store, const SchedulerOptions& options);
  ~JobScheduler();
  JobScheduler(const JobScheduler&) = delete;
  JobScheduler& operator=(const JobScheduler&) = delete;

  /// Validates the options (INVALID_ARGUMENT naming the field), finishes the scan, queues a job.
  pb::Job submit(const std::string& scan_id, const pb::JobOptions& options);
  /// The job with its live progress and queue position.
  pb::Job get(const std::string& job_id) const;
  std::vector<pb::Job> list(const std::string& scan_id) const;
  pb::Job cancel(const std::string& job_id);
  /// True while a job of the scan is queued or running.
  bool hasActiveJob(const std::string& scan_id) const;
  /// Deletes the scan from the store unless a job of it is queued or running
  /// (FAILED_PRECONDITION); atomic with submit, so a delete and a start never both succeed.
  void deleteScan(const std::string& scan_id);

  /// A counter that grows with every change of any job; waitForChange blocks until it exceeds
  /// `seen` or `until` passes, and returns it.
  uint64_t version() const;
  uint64_t waitForChange(uint64_t seen, std::chrono::steady_clock::time_point until) const;

  /// Stops taking jobs, lets running ones finish for up to grace_s, then interrupts them (they
  /// are queued again for the next start) and joins the workers. Idempotent.
  void shutdown(double grace_s);
  bool stopping() const { return stopping_; }

  /// The settings a job's options resolve to.
  recon::ReconstructOptions resolve(const pb::JobOptions& options) const;
  /// The memory a job may use (max_job_memory_bytes, or half of the physical memory).
  uint64_t maxJobMemory() const;

 private:
  struct Live {
    pb::Job job;
    std::atomic<bool> cancel{false};
    std::chrono::steady_clock::time_point train_start;
  };
  void workerLoop();
  void run(const std::string& job_id);
  void changed();                                             // with mutex_ held
  pb::Job withPosition(const pb::Job& job) const;             // with mutex_ held
  std::string activeJobOf(const std::string& scan_id) const;  // with mutex_ held; "" if none

  FrameStore& store_;
  SchedulerOptions options_;
  mutable std::mutex mutex_;
  mutable std::condition_variable changed_cv_;
  std::condition_variable work_cv_;
  std::deque<std::string> queue_;
  std::map<std::string, std::shared_ptr<Live>> live_;  ///< queued and running jobs
  uint64_t version_ = 0;
  std::atomic<bool> stopping_{false};
  std::atomic<bool> interrupt_{false};
  std::vector<std::thread> workers_;
  std::mutex shutdown_mutex_;
};

}  // namespace ngpmpc::server
