#include "ngpmpc/server/job_scheduler.h"

#include <fcntl.h>
#include <unistd.h>

#include <spdlog/spdlog.h>
#include <cmath>
#include <cstdio>

namespace ngpmpc::server {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

struct Cancelled {};

// Queued or running (a job whose end state could not be saved stays in memory, ended).
bool active(pb::JobState s) { return s == pb::JOB_QUEUED || s == pb::JOB_RUNNING; }
struct Interrupted {};

[[noreturn]] void invalid(const std::string& m) { throw ServiceError(Code::kInvalidArgument, m); }

void syncTree(const fs::path& dir) {
  for (const auto& entry : fs::directory_iterator(dir)) {
    const int fd = ::open(entry.path().c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) throw std::runtime_error("cannot open " + entry.path().string());
    const int rc = ::fsync(fd);
    ::close(fd);
    if (rc != 0) throw std::runtime_error("cannot sync " + entry.path().string());
  }
  syncDirectory(dir);
}

}  // namespace

JobScheduler::JobScheduler(FrameStore& store, const SchedulerOptions& options)
    : store_(store), options_(options) {
  if (options_.workers < 1 || options_.workers > 64)
    throw std::invalid_argument("workers must be in [1, 64]");
  if (options_.max_attempts < 1) throw std::invalid_argument("max_attempts must be >= 1");
  const std::vector<std::string>& interrupted = store_.recovery().interrupted_jobs;
  for (pb::Job job : store_.listJobs()) {
    if (job.state() == pb::JOB_RUNNING) {
      if (int(job.attempts()) >= options_.max_attempts) {
        job.set_state(pb::JOB_FAILED);
        job.set_error("the server stopped during each of this job's " +
                      std::to_string(job.attempts()) + " runs (limit " +
                      std::to_string(options_.max_attempts) + " attempts)");
        spdlog::warn("event=job_failed job={} reason=\"{}\"", job.job_id(), job.error());
      } else {
        job.set_state(pb::JOB_QUEUED);
        job.set_error("the server stopped during run " + std::to_string(job.attempts()) +
                      "; queued to run again");
        spdlog::info("event=job_requeued job={} attempts={}", job.job_id(), job.attempts());
      }
      job.set_stage(pb::STAGE_WAITING);
      job.set_iteration(0);
      store_.saveJob(job);
    }
    if (job.state() == pb::JOB_QUEUED) {
      auto live = std::make_shared<Live>();
      live->job = job;
      live_[job.job_id()] = live;
      queue_.push_back(job.job_id());
    }
  }
  if (!interrupted.empty() || !queue_.empty())
    spdlog::info("event=scheduler_recovered interrupted={} queued={}", interrupted.size(),
                 queue_.size());
  for (int i = 0; i < options_.workers; ++i) workers_.emplace_back([this] { workerLoop(); });
}

JobScheduler::~JobScheduler() { shutdown(0); }

uint64_t JobScheduler::maxJobMemory() const {
  if (options_.max_job_memory_bytes) return options_.max_job_memory_bytes;
  return uint64_t(::sysconf(_SC_PHYS_PAGES)) * uint64_t(::sysconf(_SC_PAGESIZE)) / 2;
}

recon::ReconstructOptions JobScheduler::resolve(const pb::JobOptions& o) const {
  recon::ReconstructOptions r = options_.defaults;
  if (o.iterations()) r.trainer.iterations = int(o.iterations());
  if (o.samples_per_batch()) r.trainer.samples_per_batch = int(o.samples_per_batch());
  r.esdf_voxel_m = o.esdf_voxel_m();
  r.esdf_padding_m = o.esdf_padding_m();
  if (o.mesh_voxel_m() > 0) r.extraction.mesh_voxel_m = o.mesh_voxel_m();
  if (o.density_threshold() > 0) r.extraction.density_threshold = o.density_threshold();
  if (o.unobserved() == pb::UNOBSERVED_FREE) r.extraction.unobserved_free = true;
  if (o.unobserved() == pb::UNOBSERVED_OCCUPIED) r.extraction.unobserved_free = false;
  if (o.seed()) r.trainer.seed = o.seed();
  if (o.no_pose_refinement()) r.trainer.refine_poses = false;
  if (o.holdout_every() < 0) r.holdout_every = 0;
  if (o.holdout_every() > 0) r.holdout_every = o.holdout_every();
  if (o.downscale() > 0) r.downscale = int(o.downscale());
  return r;
}

pb::Job JobScheduler::submit(const std::string& scan_id, const pb::JobOptions& o) {
  if (stopping_) throw ServiceError(Code::kUnavailable, "server: shutting down; submit later");
  auto range = [](const char* name, double v, double lo, double hi) {
    if (std::isfinite(v) && (v == 0 || (v >= lo && v <= hi))) return;
    char text[160];
    std::snprintf(text, sizeof(text),
                  "options.%s: %.10g is outside [%.10g, %.10g] (0: the "
                  "server's default)",
                  name, v, lo, hi);
    invalid(text);
  };
  // The trainer's own ranges (recon::trainerParameters()), 0 meaning the server default.
  for (const auto& [name, value] :
       {std::pair<const char*, double>{"iterations", double(o.iterations())},
        {"samples_per_batch", double(o.samples_per_batch())}}) {
    const auto* p = findParameter(recon::trainerParameters(), name);
    range(name, value, p->lo, p->hi);
  }
  range("esdf_voxel_m", o.esdf_voxel_m(), 0.0005, 0.5);
  range("esdf_padding_m", o.esdf_padding_m(), 0.0, 1.0);
  // The extraction's own ranges (recon::extractionParameters()), 0 meaning the server default.
  for (const auto& [name, value] :
       {std::pair<const char*, double>{"mesh_voxel_m", o.mesh_voxel_m()},
        {"density_threshold", o.density_threshold()}}) {
    const auto* p = findParameter(recon::extractionParameters(), name);
    range(name, value, p->lo, p->hi);
  }
  if (o.esdf_padding_m() > 0 && o.esdf_voxel_m() == 0)
    invalid("options.esdf_padding_m: needs options.esdf_voxel_m");
  if (o.holdout_every() < -1 || o.holdout_every() > 1000)
    invalid("options.holdout_every: must be in [-1, 1000]");
  if (o.downscale() > uint32_t(recon::ReconstructOptions::kMaxDownscale))
    invalid("options.downscale: must be in [0, " +
            std::to_string(recon::ReconstructOptions::kMaxDownscale) + "]");
  if (o.unobserved() < 0 || o.unobserved() > pb::UNOBSERVED_FREE)
    invalid("options.unobserved: unknown policy " + std::to_string(o.unobserved()));
  const pb::Scan scan = store_.getScan(scan_id, false);
  constexpr uint32_t kMin = CameraIntrinsics::kMinSide;
  if (const uint32_t d = o.downscale();
      d > 0 && (scan.intrinsics().width() / d < kMin || scan.intrinsics().height() / d < kMin))
    invalid("options.downscale: " + std::to_string(d) + " leaves fewer than " +
            std::to_string(kMin) + " x " + std::to_string(kMin) + " pixels of the " +
            std::to_string(scan.intrinsics().width()) + "x" +
            std::to_string(scan.intrinsics().height()) + " frames");
  if (o.esdf_voxel_m() > 0) {
    uint64_t values = 1;
    const pb::Box& w = scan.workspace();
    const double lo[3] = {w.min().x(), w.min().y(), w.min().z()};
    const double hi[3] = {w.max().x(), w.max().y(), w.max().z()};
    for (int a = 0; a < 3; ++a)
      values *=
          uint64_t(std::ceil((hi[a] - lo[a] + 2 * o.esdf_padding_m()) / o.esdf_voxel_m())) + 1;
    if (values > options_.max_esdf_values)
      throw ServiceError(Code::kResourceExhausted,
                         "options.esdf_voxel_m: the grid would hold " + std::to_string(values) +
                             " values, the limit is " + std::to_string(options_.max_esdf_values));
  }
  pb::JobOptions resolved_options = o;
  const recon::ReconstructOptions resolved = resolve(o);
  if (const std::string e = resolved.trainer.validate(); !e.empty()) invalid("options: " + e);
  {
    const pb::Box& w = scan.workspace();
    const Eigen::AlignedBox3d box(Eigen::Vector3d(w.min().x(), w.min().y(), w.min().z()),
                                  Eigen::Vector3d(w.max().x(), w.max().y(), w.max().z()));
    const recon::MemoryEstimate need =
        recon::estimateMemory(resolved, box, scan.frame_count(), int(scan.intrinsics().width()),
                              int(scan.intrinsics().height()));
    const uint64_t limit = maxJobMemory();
    if (need.total() > limit)
      throw ServiceError(Code::kResourceExhausted,
                         "options: the job would need about " + need.describe() +
                             ", the limit is " + std::to_string(limit >> 20) +
                             " MiB (max_job_memory); use a coarser mesh_voxel_m or esdf_voxel_m, "
                             "or a larger downscale");
  }
  resolved_options.set_iterations(uint32_t(resolved.trainer.iterations));

  std::lock_guard lock(mutex_);
  if (int(queue_.size()) >= options_.max_queued_jobs)
    throw ServiceError(Code::kResourceExhausted,
                       "jobs: " + std::to_string(queue_.size()) + " are queued, the limit is " +
                           std::to_string(options_.max_queued_jobs) +
                           " (max_queued_jobs); start this one when the queue is shorter");
  pb::Job job = store_.createJob(scan_id, resolved_options);
  auto live = std::make_shared<Live>();
  live->job = job;
  live_[job.job_id()] = live;
  queue_.push_back(job.job_id());
  spdlog::info("event=job_queued job={} scan={} iterations={} position={}", job.job_id(), scan_id,
               job.iterations_total(), queue_.size() - 1);
  changed();
  work_cv_.notify_one();
  return withPosition(job);
}

pb::Job JobScheduler::withPosition(const pb::Job& job) const {
  pb::Job j = job;
  j.set_queue_position(0);
  if (j.state() == pb::JOB_QUEUED)
    for (size_t i = 0; i < queue_.size(); ++i)
      if (queue_[i] == j.job_id()) j.set_queue_position(uint32_t(i));
  return j;
}

pb::Job JobScheduler::get(const std::string& job_id) const {
  {
    std::lock_guard lock(mutex_);
    if (auto it = live_.find(job_id); it != live_.end()) return withPosition(it->second->job);
  }
  return store_.getJob(job_id);
}

std::vector<pb::Job> JobScheduler::list(const std::string& scan_id) const {
  std::vector<pb::Job> jobs = store_.listJobs(scan_id);
  std::lock_guard lock(mutex_);
  for (pb::Job& j : jobs)
    if (auto it = live_.find(j.job_id()); it != live_.end()) j = withPosition(it->second->job);
  return jobs;
}

pb::Job JobScheduler::cancel(const std::string& job_id) {
  std::unique_lock lock(mutex_);
  auto it = live_.find(job_id);
  if (it == live_.end()) {
    lock.unlock();
    const pb::Job job = store_.getJob(job_id);  // NOT_FOUND when unknown
    throw ServiceError(Code::kFailedPrecondition, "job_id: " + job_id + " has already ended (" +
                                                      pb::JobState_Name(job.state()) + ")");
  }
  std::shared_ptr<Live> live = it->second;
  if (live->job.state() == pb::JOB_QUEUED) {
    std::erase(queue_, job_id);
    live->job.set_state(pb::JOB_CANCELLED);
    live->job.set_stage(pb::STAGE_DONE);
    live->job.set_error("cancelled by a client while queued");
    store_.saveJob(live->job);
    live_.erase(it);
    spdlog::info("event=job_cancelled job={} while=queued", job_id);
    changed();
    return live->job;
  }
  live->cancel = true;  // the worker sees it at the next training step
  spdlog::info("event=job_cancel_requested job={}", job_id);
  return withPosition(live->job);
}

std::string JobScheduler::activeJobOf(const std::string& scan_id) const {
  for (const auto& [id, live] : live_)
    if (live->job.scan_id() == scan_id && active(live->job.state())) return id;
  return "";
}

bool JobScheduler::hasActiveJob(const std::string& scan_id) const {
  std::lock_guard lock(mutex_);
  return !activeJobOf(scan_id).empty();
}

void JobScheduler::deleteScan(const std::string& scan_id) {
  store_.getScan(scan_id, false);  // NOT_FOUND first
  // Under the scheduler's lock, which submit holds while it records a job: the check and the
  // delete are one step against any start of the same scan.
  std::lock_guard lock(mutex_);
  if (const std::string id = activeJobOf(scan_id); !id.empty())
    throw ServiceError(Code::kFailedPrecondition, "scan_id: " + scan_id + " has job " + id +
                                                      " queued or running; cancel it first");
  store_.deleteScan(scan_id);
}

uint64_t JobScheduler::version() const {
  std::lock_guard lock(mutex_);
  return version_;
}

uint64_t JobScheduler::waitForChange(uint64_t seen, Clock::time_point until) const {
  std::unique_lock lock(mutex_);
  changed_cv_.wait_until(lock, until, [&] { return version_ > seen || stopping_; });
  return version_;
}

void JobScheduler::changed() {
  ++version_;
  changed_cv_.notify_all();
}

void JobScheduler::workerLoop() {
  while (true) {
    std::string id;
    {
      std::unique_lock lock(mutex_);
      work_cv_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (stopping_) return;
      id = queue_.front();
      queue_.pop_front();
      changed();
    }
    try {
      run(id);
    } catch (const std::exception& e) {  // run() handles its own failures; this is the backstop
      spdlog::error("event=worker_error job={} reason=\"{}\"", id, e.what());
    }
  }
}

void JobScheduler::run(const std::string& job_id) {
  std::shared_ptr<Live> live;
  pb::Job job;
  {
    std::lock_guard lock(mutex_);
    // A cancel between the worker taking the id off the queue and this lock found the job
    // still queued and ended it: nothing to run.
    const auto it = live_.find(job_id);
    if (it == live_.end()) return;
    live = it->second;
    live->job.set_state(pb::JOB_RUNNING);
    live->job.set_stage(pb::STAGE_LOADING);
    live->job.set_attempts(live->job.attempts() + 1);
    live->job.set_error("");
    job = live->job;
    changed();
  }
  spdlog::info("event=job_started job={} scan={} attempt={}", job_id, job.scan_id(),
               job.attempts());
  const fs::path result = store_.jobResultDir(job_id);
  const fs::path partial = result.parent_path() / "partial";
  // Ends the job. A storage error while saving the end state leaves the job in memory with
  // that reason (FAILED), so that the server stays up and a client sees why.
  const auto finish = [&](pb::JobState state, const std::string& error) {
    std::lock_guard lock(mutex_);
    live->job.set_state(state);
    live->job.set_stage(state == pb::JOB_QUEUED ? pb::STAGE_WAITING : pb::STAGE_DONE);
    live->job.set_error(error);
    live->job.set_eta_s(state == pb::JOB_SUCCEEDED ? 0 : -1);
    try {
      store_.saveJob(live->job);
      if (state != pb::JOB_QUEUED) live_.erase(job_id);
    } catch (const std::exception& e) {
      live->job.set_state(pb::JOB_FAILED);
      live->job.set_stage(pb::STAGE_DONE);
      live->job.set_error(error.empty() ? std::string("storage: ") + e.what()
                                        : error + "; then storage: " + e.what());
      spdlog::error("event=job_state_not_saved job={} reason=\"{}\"", job_id, e.what());
    }
    changed();
  };
  try {
    store_.saveJob(job);  // RUNNING is durable before any work: a crash now is seen at restart
    const recon::ReconstructOptions options = resolve(job.options());
    std::error_code ec;
    fs::remove_all(result.parent_path(), ec);
    fs::create_directories(partial);
    syncDirectory(result.parent_path().parent_path());  // jobs/<id> is durable in jobs/
    const fs::path dataset = store_.writeDataset(job.scan_id());
    const int total = options.trainer.iterations;
    const recon::StepCallback on_step = [&](const recon::TrainingStats& s) {
      if (live->cancel) throw Cancelled{};
      if (interrupt_) throw Interrupted{};
      std::lock_guard lock(mutex_);
      if (s.iteration <= 1) live->train_start = Clock::now();
      pb::Job& j = live->job;
      j.set_stage(s.iteration >= total ? pb::STAGE_EXTRACTING : pb::STAGE_TRAINING);
      j.set_iteration(uint32_t(s.iteration));
      j.set_loss(s.loss_ema);
      j.set_psnr_db(s.psnr);
      const double elapsed =
          std::chrono::duration<double>(Clock::now() - live->train_start).count();
      j.set_eta_s(s.iteration > 1 ? elapsed / (s.iteration - 1) * (total - s.iteration) : -1);
      if (s.iteration % 100 == 0 || s.iteration == total)
        spdlog::info(
            "event=job_progress job={} iteration={}/{} loss={:.5f} psnr_db={:.2f} "
            "eta_s={:.0f}",
            job_id, s.iteration, total, s.loss_ema, s.psnr, j.eta_s());
      changed();
      return true;
    };
    {
      std::lock_guard lock(mutex_);
      live->job.set_stage(pb::STAGE_TRAINING);
      live->train_start = Clock::now();
      changed();
    }
    // Between the stages after training: a cancel or a shutdown takes effect there too.
    const recon::StageCallback on_stage = [&](const char*) {
      if (live->cancel) throw Cancelled{};
      if (interrupt_) throw Interrupted{};
      std::lock_guard lock(mutex_);
      live->job.set_stage(pb::STAGE_EXTRACTING);
      changed();
    };
    const nlohmann::json report = recon::reconstruct(dataset, options, partial, on_step, on_stage);
    if (live->cancel) throw Cancelled{};  // a cancel during the last stage: no results
    FrameStore::writeResultManifest(partial);
    syncTree(partial);
    fs::rename(partial, result);
    syncDirectory(result.parent_path());
    {
      std::lock_guard lock(mutex_);
      pb::JobSummary* s = live->job.mutable_summary();
      s->set_frames_train(report["frames"]["train"].get<uint32_t>());
      s->set_frames_held_out(report["frames"]["held_out"].get<uint32_t>());
      s->set_final_loss(report["final_loss"].get<double>());
      s->set_train_psnr_db(report["train_psnr_db"].get<double>());
      s->set_held_out_psnr_db(report["held_out_psnr_db"].is_null()
                                  ? std::nan("")
                                  : report["held_out_psnr_db"].get<double>());
      s->set_mesh_triangles(report["mesh"]["triangles"].get<uint64_t>());
      s->set_train_s(report["timings"]["train_s"].get<double>());
      s->set_total_s(report["timings"]["total_s"].get<double>());
      s->set_report_json(report.dump());
    }
    finish(pb::JOB_SUCCEEDED, "");
    spdlog::info("event=job_succeeded job={} train_s={:.1f} total_s={:.1f}", job_id,
                 report["timings"]["train_s"].get<double>(),
                 report["timings"]["total_s"].get<double>());
  } catch (const Cancelled&) {
    finish(pb::JOB_CANCELLED, "cancelled by a client while running");
    spdlog::info("event=job_cancelled job={} while=running", job_id);
  } catch (const Interrupted&) {
    {
      std::lock_guard lock(mutex_);
      live->job.set_attempts(live->job.attempts() - 1);  // a clean stop uses up no attempt
      live->job.set_iteration(0);
    }
    finish(pb::JOB_QUEUED, "interrupted by a server shutdown; runs again at the next start");
    spdlog::info("event=job_interrupted job={} reason=shutdown", job_id);
  } catch (const std::exception& e) {
    finish(pb::JOB_FAILED, e.what());
    spdlog::error("event=job_failed job={} reason=\"{}\"", job_id, e.what());
  }
  std::error_code ec;
  fs::remove_all(partial, ec);
}

void JobScheduler::shutdown(double grace_s) {
  std::lock_guard guard(shutdown_mutex_);
  if (workers_.empty()) return;
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
    work_cv_.notify_all();
    changed();
  }
  // Let running jobs finish within the grace period, then interrupt them.
  const auto until = Clock::now() + std::chrono::duration<double>(std::max(grace_s, 0.0));
  {
    std::unique_lock lock(mutex_);
    changed_cv_.wait_until(lock, until, [&] {
      for (const auto& [id, live] : live_)
        if (live->job.state() == pb::JOB_RUNNING) return false;
      return true;
    });
  }
  interrupt_ = true;
  for (std::thread& t : workers_) t.join();
  workers_.clear();
}

}  // namespace ngpmpc::server
