#include "ngpmpc/robot/scan_session.h"

#include <algorithm>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <thread>

#include "ngpmpc/model/ik.h"
#include "ngpmpc/robot/bus_reach.h"
#include "ngpmpc/robot/joint_bus_master.h"

namespace ngpmpc::robot {

using Clock = std::chrono::steady_clock;

Eigen::VectorXd readJointPositions(bus::CanTransport& bus, const model::RobotModel& model,
                                   double timeout_s) {
  JointBusMaster master(bus, model.limits());
  master.start();
  const auto until = Clock::now() + std::chrono::microseconds(int64_t(timeout_s * 1e6));
  JointBusStates s;
  while (true) {
    master.latest(&s);
    bool all = true;
    for (int64_t t : s.received_ns) all &= t != 0;
    if (all) break;
    if (Clock::now() > until) {
      master.stop();
      throw std::runtime_error("bus " + bus.name() + ": no state of every joint within " +
                               std::to_string(timeout_s) + " s (is the bridge running?)");
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  master.stop();
  return Eigen::VectorXd(s.q.head(model.dof()));
}

DenseGrid priorEsdf(const Eigen::AlignedBox3d& ws, double table_top_z, double voxel_m,
                    double padding_m) {
  Eigen::Vector3d lo = ws.min() - Eigen::Vector3d::Constant(padding_m);
  Eigen::Vector3d hi = ws.max() + Eigen::Vector3d::Constant(padding_m);
  lo.z() = std::min(lo.z(), table_top_z - 0.1);
  hi.z() = std::max(hi.z(), ws.max().z() + 0.8);
  DenseGrid grid(GridSpec::covering(lo, hi, voxel_m));
  const GridSpec& g = grid.spec();
  for (int i = 0; i < g.dims.x(); ++i)
    for (int j = 0; j < g.dims.y(); ++j)
      for (int k = 0; k < g.dims.z(); ++k) {
        const Eigen::Vector3d p = g.point(i, j, k);
        // Signed distance to the box (negative inside), then the union with the half-space.
        const Eigen::Vector3d d = (p - ws.center()).cwiseAbs() - ws.sizes() / 2;
        const double box = d.cwiseMax(0.0).norm() + std::min(d.maxCoeff(), 0.0);
        grid.at(i, j, k) = float(std::min(box, p.z() - table_top_z));
      }
  return grid;
}

ScanSessionResult runScanSession(bus::CanTransport& bus, const model::RobotModel& model,
                                 CameraSource& camera,
                                 const std::function<void(const Eigen::VectorXd&)>& arm_at,
                                 ReconstructionClient& client, const std::string& scan_id,
                                 const ScanPlan& plan, const EsdfMap& prior,
                                 const ScanSessionOptions& o, const std::atomic<bool>& stop,
                                 const std::function<void(const std::string&)>& log) {
  const auto start = Clock::now();
  auto say = [&](const std::string& s) {
    if (log) log(s);
  };
  ScanSessionResult result;
  result.scan_id = scan_id;
  result.views_planned = int(plan.views.size());

  // The uploader: frames leave as soon as they are captured; each upload first asks the server
  // what it holds, so a frame stored before a lost acknowledgement is not sent again.
  std::mutex mutex;
  std::condition_variable cv;
  std::deque<UploadFrame> queue;
  bool done = false;
  std::string upload_error;
  std::thread uploader([&] {
    while (true) {
      UploadFrame f;
      {
        std::unique_lock lock(mutex);
        cv.wait(lock, [&] { return done || !queue.empty(); });
        if (queue.empty()) return;
        f = std::move(queue.front());
        queue.pop_front();
      }
      double backoff = 0.2;
      const auto until = Clock::now() + std::chrono::microseconds(int64_t(o.upload_retry_s * 1e6));
      while (true) {
        try {
          const UploadProgress p = client.upload(scan_id, {f});
          std::lock_guard lock(mutex);
          result.frames_stored += int(p.stored);
          result.frames_repeated += int(p.already_stored);
          break;
        } catch (const RpcError& e) {
          const bool transient = e.code() == grpc::StatusCode::UNAVAILABLE ||
                                 e.code() == grpc::StatusCode::DEADLINE_EXCEEDED;
          if (!transient || Clock::now() > until || stop) {
            std::lock_guard lock(mutex);
            upload_error = e.what();
            return;
          }
          {
            std::lock_guard lock(mutex);
            ++result.upload_retries;
          }
          say("upload of frame " + std::to_string(f.index) + " failed (" +
              RpcError::codeName(e.code()) + "); retrying in " +
              std::to_string(backoff).substr(0, 4) + " s");
          std::this_thread::sleep_for(std::chrono::microseconds(int64_t(backoff * 1e6)));
          backoff = std::min(backoff * 2, 5.0);
        }
      }
    }
  });
  auto finishUploads = [&] {
    {
      std::lock_guard lock(mutex);
      done = true;
    }
    cv.notify_all();
    uploader.join();
  };

  try {
    BusReachOptions reach;
    reach.steps = o.reach_steps;
    reach.rate_hz = o.rate_hz;
    reach.guidance = false;
    reach.arrive_m = o.arrive_m;
    reach.arrive_deg = o.arrive_deg;
    // Generous: a slow controller (a sanitizer build) runs late, not wrong.
    reach.timeout_s = std::max(30.0, 20.0 * o.reach_steps / o.rate_hz);
    for (size_t v = 0; v < plan.views.size() && !stop; ++v) {
      {
        std::lock_guard lock(mutex);
        if (!upload_error.empty()) break;
      }
      reach.seed = o.seed + v;
      // A configuration for the view, solved from where the arm is (so in its own branch: the
      // plan's, solved from the start, can lie in another, from which the goal reaches after the
      // scan failed). Without it the controller, which weighs the tool's rotation lightly,
      // ended moves 32 degrees (mean) off the view's rotation.
      reach.q_goal.resize(0);
      if (o.joint_hints) {
        model::IkOptions ik;
        ik.restarts = 0;
        if (auto q = model::solveIk(model, plan.views[v].T_base_tcp,
                                    readJointPositions(bus, model, 1.0), ik))
          reach.q_goal = *q;
      }
      const BusReachResult r =
          runBusReach(bus, model, prior, o.mppi, plan.views[v].T_base_tcp, reach, stop);
      if (!r.completed) {
        say("view " + std::to_string(v) + ": move stopped (" + r.stop_reason + "); skipped");
        continue;
      }
      ++result.views_reached;
      result.moves.push_back({r.steps, r.arrived, r.goal_error_m, r.goal_error_deg});
      result.max_goal_error_m = std::max(result.max_goal_error_m, r.goal_error_m);
      std::this_thread::sleep_for(std::chrono::microseconds(int64_t(o.settle_s * 1e6)));
      const Eigen::VectorXd q = readJointPositions(bus, model, 1.0);
      if (arm_at) arm_at(q);
      CameraFrame frame;
      if (!camera.grab(&frame, 2000)) {
        say("view " + std::to_string(v) + ": no frame from " + camera.name() + "; skipped");
        continue;
      }
      cv::Mat bgr;
      cv::cvtColor(frame.rgb, bgr, cv::COLOR_RGB2BGR);
      std::vector<uchar> jpeg;
      cv::imencode(".jpg", bgr, jpeg, {cv::IMWRITE_JPEG_QUALITY, o.jpeg_quality});
      UploadFrame f;
      f.index = uint32_t(result.frames_captured++);
      f.encoding = rpb::JPEG;
      f.T_base_camera = model.tipPose(q) * o.T_tcp_camera;
      f.timestamp_ns = frame.timestamp_ns;
      f.bytes.assign(jpeg.begin(), jpeg.end());
      {
        std::lock_guard lock(mutex);
        queue.push_back(std::move(f));
      }
      cv.notify_one();
      say("view " + std::to_string(v + 1) + "/" + std::to_string(plan.views.size()) +
          " captured (tool " + std::to_string(1000 * r.goal_error_m).substr(0, 5) +
          " mm from the view after " + std::to_string(r.steps) + " control steps)");
    }
  } catch (...) {
    finishUploads();
    throw;
  }
  finishUploads();
  if (!upload_error.empty()) throw std::runtime_error("scan upload: " + upload_error);
  result.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  return result;
}

}  // namespace ngpmpc::robot
