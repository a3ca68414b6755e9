// `ngpmpc-robot scan` and `ngpmpc-robot run`: the wrist scan over the joint bus, streamed to the
// reconstruction server; `run` then reconstructs and reaches goals on the downloaded ESDF.

#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <csignal>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>

#include "ngpmpc/bus/can_transport.h"
#include "ngpmpc/common/dense_grid.h"
#include "ngpmpc/common/number_list.h"
#include "ngpmpc/robot/bus_reach.h"
#include "ngpmpc/robot/camera/playback_camera.h"
#include "ngpmpc/robot/camera/v4l2_camera.h"
#include "ngpmpc/robot/hand_eye.h"
#include "ngpmpc/robot/reach_controller.h"
#include "ngpmpc/robot/scan_session.h"
#include "ngpmpc/sim/wrist_camera.h"
#include "remote_reconstruct.h"

namespace ngpmpc::robot {

namespace {

std::atomic<bool> g_stop{false};
void onSignal(int) { g_stop = true; }

struct ScanArgs {
  ServerArgs server;
  std::string can, camera, workspace_text, intrinsics_text, json, size_text = "640x480";
  std::string hand_eye = std::string(NGPMPC_ROBOTS_DIR) + "/panda/cameras.yaml";
  std::string camera_name = "wrist";
  double table_top = NAN;
  int views = 0;
  int reach_steps = 150;
  double arrive_mm = 1000 * ScanSessionOptions{}.arrive_m;
  double arrive_deg = ScanSessionOptions{}.arrive_deg;
  bool no_joint_hints = false;
  int particles = MppiOptions{}.particles;
  uint64_t seed = 1;
  double retry_s = 300;
  // run
  JobArgs job;
  std::string out = "out/run";
  std::vector<std::string> goals;
  int goal_steps = 500;
  double goal_arrive_mm = 1, goal_arrive_deg = 2;
};

void addScanOptions(CLI::App* cmd, ScanArgs& a) {
  a.server.add(cmd);
  cmd->add_option("--can", a.can, "joint bus: mock:NAME or socketcan:IFNAME");
  cmd->add_option("--camera", a.camera, "sim:SCENE.json | v4l2:/dev/videoN | folder:DIR")
      ->required();
  cmd->add_option("--hand-eye", a.hand_eye, "cameras.yaml with the camera's hand-eye entry")
      ->capture_default_str();
  cmd->add_option("--camera-name", a.camera_name, "the entry's name in --hand-eye")
      ->capture_default_str();
  cmd->add_option("--workspace", a.workspace_text,
                  "xmin,ymin,zmin,xmax,ymax,zmax (default: the scene's or the dataset's)");
  cmd->add_option("--table-top", a.table_top, "table top z in m (default: the scene's, else 0)");
  cmd->add_option("--views", a.views, "use this many of the planned views (0: all)")
      ->check(CLI::Range(0, 10000));
  cmd->add_option("--size", a.size_text, "sim and v4l2 image size WxH")->capture_default_str();
  cmd->add_option("--intrinsics", a.intrinsics_text, "v4l2: fx,fy,cx,cy in pixels");
  cmd->add_option("--reach-steps", a.reach_steps, "control steps per move between views")
      ->check(CLI::Range(20, 5000))
      ->capture_default_str();
  cmd->add_option("--arrive-mm", a.arrive_mm,
                  "a move ends once the tool stays this close to its view (0: all reach steps)")
      ->check(CLI::Range(0.0, 100.0))
      ->capture_default_str();
  cmd->add_option("--arrive-deg", a.arrive_deg,
                  "... and its rotation within this angle of the view's (0: not checked)")
      ->check(CLI::Range(0.0, 180.0))
      ->capture_default_str();
  cmd->add_flag("--no-joint-hints", a.no_joint_hints,
                "move by the tool pose alone, not also towards an IK solution for the view");
  cmd->add_option("--particles", a.particles, "MPPI rollouts per step")
      ->check(CLI::Range(8, 100000))
      ->capture_default_str();
  cmd->add_option("--retry-s", a.retry_s, "keep retrying an unreachable server this long")
      ->capture_default_str();
  cmd->add_option("--seed", a.seed, "seed of the planner, controller and simulated camera")
      ->capture_default_str();
  cmd->add_option("--json", a.json, "write the summary here");
}

nlohmann::json movesJson(const std::vector<ScanSessionResult::Move>& moves) {
  nlohmann::json out = nlohmann::json::array();
  for (const ScanSessionResult::Move& m : moves)
    out.push_back({{"steps", m.steps},
                   {"arrived", m.arrived},
                   {"error_mm", 1000 * m.error_m},
                   {"error_deg", m.error_deg}});
  return out;
}

Eigen::AlignedBox3d boxOf(const std::string& text) {
  const std::vector<double> v = parseNumberList(text, "--workspace");
  if (v.size() != 6) throw std::invalid_argument("--workspace: expected 6 numbers");
  return {Eigen::Vector3d(v[0], v[1], v[2]), Eigen::Vector3d(v[3], v[4], v[5])};
}

// The chosen camera, its intrinsics, the workspace and whether poses come from the arm.
struct CameraSetup {
  std::unique_ptr<sim::Scene> scene;
  std::unique_ptr<CameraSource> camera;
  PlaybackCamera* playback = nullptr;
  CameraIntrinsics intrinsics;
  Eigen::AlignedBox3d workspace;
  double table_top = 0;
};

CameraSetup openCamera(const ScanArgs& a, const model::RobotModel& model,
                       std::function<Eigen::VectorXd()> joints) {
  CameraSetup s;
  const auto colon = a.camera.find(':');
  const std::string kind = a.camera.substr(0, colon), where = a.camera.substr(colon + 1);
  int w = 640, h = 480;
  if (std::sscanf(a.size_text.c_str(), "%dx%d", &w, &h) != 2)
    throw std::invalid_argument("--size: expected WxH, e.g. 640x480");
  if (colon == std::string::npos || where.empty())
    throw std::invalid_argument(
        "--camera: expected sim:SCENE.json, v4l2:/dev/videoN or folder:DIR");
  if (kind == "sim") {
    s.scene = std::make_unique<sim::Scene>(sim::loadScene(where));
    sim::WristCameraOptions o;
    o.intrinsics = CameraIntrinsics::fromFov(w, h, 70);
    o.T_tcp_camera = loadHandEye(a.hand_eye, a.camera_name);
    o.seed = a.seed;
    s.intrinsics = o.intrinsics;
    s.workspace = Eigen::AlignedBox3d(s.scene->workspace_min, s.scene->workspace_max);
    s.table_top = s.scene->table.top_z;
    s.camera = std::make_unique<sim::SimulatedWristCamera>(*s.scene, model, std::move(joints), o);
  } else if (kind == "folder") {
    auto p = std::make_unique<PlaybackCamera>(where);
    s.playback = p.get();
    s.intrinsics = p->dataset().intrinsics;
    const nlohmann::json& ws = p->dataset().extra.value("workspace", nlohmann::json());
    if (ws.is_object())
      s.workspace = Eigen::AlignedBox3d(Eigen::Vector3d(ws["min"][0], ws["min"][1], ws["min"][2]),
                                        Eigen::Vector3d(ws["max"][0], ws["max"][1], ws["max"][2]));
    s.camera = std::move(p);
  } else if (kind == "v4l2") {
    V4l2Options o;
    o.device = where;
    o.width = w;
    o.height = h;
    auto cam = std::make_unique<V4l2Camera>(o);
    if (a.intrinsics_text.empty())
      throw std::invalid_argument("--intrinsics: required with a v4l2 camera (fx,fy,cx,cy)");
    const std::vector<double> k = parseNumberList(a.intrinsics_text, "--intrinsics");
    if (k.size() != 4) throw std::invalid_argument("--intrinsics: expected fx,fy,cx,cy");
    s.intrinsics.width = cam->width();
    s.intrinsics.height = cam->height();
    s.intrinsics.fx = k[0];
    s.intrinsics.fy = k[1];
    s.intrinsics.cx = k[2];
    s.intrinsics.cy = k[3];
    s.camera = std::move(cam);
  } else {
    throw std::invalid_argument("--camera: unknown kind '" + kind + "' (sim, v4l2 or folder)");
  }
  if (!a.workspace_text.empty()) s.workspace = boxOf(a.workspace_text);
  if (std::isfinite(a.table_top)) s.table_top = a.table_top;
  if (s.workspace.isEmpty())
    throw std::invalid_argument("--workspace: required (the camera gives none)");
  return s;
}

struct ScanOutcome {
  std::string scan_id;
  nlohmann::json summary;
};

ScanOutcome scan(const ScanArgs& a, ReconstructionClient& client, const model::RobotModel& model,
                 std::unique_ptr<bus::CanTransport>& bus) {
  std::mutex q_mutex;
  Eigen::VectorXd q_now = Eigen::VectorXd::Zero(model.dof());
  CameraSetup cam = openCamera(a, model, [&] {
    std::lock_guard lock(q_mutex);
    return q_now;
  });
  ScanOutcome out;
  if (cam.playback) {  // a recorded scan: its frames as stored, with their poses; no arm
    std::vector<UploadFrame> frames;
    CameraFrame frame;
    while (cam.playback->grab(&frame, 0)) {
      UploadFrame f;
      f.index = uint32_t(frame.sequence);
      f.encoding = cam.playback->encodedIsJpeg() ? rpb::JPEG : rpb::PNG;
      f.T_base_camera = cam.playback->pose();
      f.timestamp_ns = frame.timestamp_ns;
      f.bytes = cam.playback->encoded();
      frames.push_back(std::move(f));
    }
    out.scan_id =
        client.createScan(cam.intrinsics, cam.workspace, "base", a.camera, uint32_t(frames.size()))
            .scan_id();
    const UploadProgress p = client.uploadWithRetry(out.scan_id, frames, a.retry_s);
    out.summary = {{"scan_id", out.scan_id},
                   {"camera", a.camera},
                   {"frames_captured", frames.size()},
                   {"frames_stored", p.stored},
                   {"frames_on_server", client.getScan(out.scan_id).frame_count()}};
    return out;
  }
  if (a.can.empty()) throw std::invalid_argument("--can: required to move the arm");
  bus = bus::openTransport(a.can);
  const Eigen::VectorXd q0 = readJointPositions(*bus, model, 5.0);
  ScanPlanOptions po;
  po.T_tcp_camera = loadHandEye(a.hand_eye, a.camera_name);
  po.intrinsics = cam.intrinsics;
  po.seed = a.seed;
  ScanPlan plan = planScan(model, cam.workspace, cam.table_top, q0, po);
  if (a.views > 0 && a.views < int(plan.views.size())) {
    std::vector<ScanView> kept;
    for (int i = 0; i < a.views; ++i)
      kept.push_back(plan.views[size_t(i) * plan.views.size() / size_t(a.views)]);
    plan.views = kept;
    plan.coverage = scanCoverage(plan.views, cam.workspace, po);
  }
  spdlog::info("scan plan: {} views, coverage {:.1f} % of the workspace cells by >= 3 views",
               plan.views.size(), 100 * plan.coverage);
  out.scan_id = client
                    .createScan(cam.intrinsics, cam.workspace, "base", "wrist scan " + a.camera,
                                uint32_t(plan.views.size()))
                    .scan_id();
  spdlog::info("scan={} created on {}", out.scan_id, client.getScan(out.scan_id).scan_id());
  const EsdfMap prior(priorEsdf(cam.workspace, cam.table_top));
  ScanSessionOptions so;
  so.T_tcp_camera = po.T_tcp_camera;
  so.reach_steps = a.reach_steps;
  so.arrive_m = a.arrive_mm / 1000;
  so.arrive_deg = a.arrive_deg;
  so.joint_hints = !a.no_joint_hints;
  so.mppi.particles = a.particles;
  so.upload_retry_s = a.retry_s;
  so.seed = a.seed;
  const ScanSessionResult r = runScanSession(
      *bus, model, *cam.camera,
      [&](const Eigen::VectorXd& q) {
        std::lock_guard lock(q_mutex);
        q_now = q;
      },
      client, out.scan_id, plan, prior, so, g_stop,
      [](const std::string& s) { spdlog::info("{}", s); });
  const rpb::Scan stored = client.getScan(out.scan_id);
  out.summary = {{"scan_id", out.scan_id},
                 {"camera", a.camera},
                 {"views_planned", r.views_planned},
                 {"views_reached", r.views_reached},
                 {"coverage_pct", 100 * plan.coverage},
                 {"frames_captured", r.frames_captured},
                 {"frames_stored", r.frames_stored},
                 {"frames_sent_again", r.frames_repeated},
                 {"frames_on_server", stored.frame_count()},
                 {"upload_retries", r.upload_retries},
                 {"max_view_error_mm", 1000 * r.max_goal_error_m},
                 {"moves", movesJson(r.moves)},
                 {"seconds", r.seconds}};
  if (int(stored.frame_count()) != r.frames_captured)
    throw std::runtime_error("scan: " + std::to_string(r.frames_captured) + " frames captured, " +
                             std::to_string(stored.frame_count()) + " on the server");
  spdlog::info("scan done: {}", out.summary.dump());
  return out;
}

}  // namespace

std::function<int()> addScanCommands(CLI::App& app) {
  auto a = std::make_shared<ScanArgs>();
  CLI::App* scan_cmd = app.add_subcommand(
      "scan", "scan the workspace with the wrist camera and stream the frames to the server");
  addScanOptions(scan_cmd, *a);
  CLI::App* run_cmd = app.add_subcommand(
      "run", "scan, reconstruct on the server, then reach goals on the downloaded ESDF");
  addScanOptions(run_cmd, *a);
  a->job.add(run_cmd);
  run_cmd->add_option("--out", a->out, "folder for the ESDF, mesh and summary")
      ->capture_default_str();
  run_cmd->add_option("--goal", a->goals, "x,y,z[,yaw] tool goal (repeat for several)");
  run_cmd->add_option("--goal-steps", a->goal_steps, "control steps per goal, at most")
      ->capture_default_str();
  run_cmd
      ->add_option("--goal-arrive-mm", a->goal_arrive_mm,
                   "a reach ends once the tool stays this close to its goal (0: all steps)")
      ->check(CLI::Range(0.0, 100.0))
      ->capture_default_str();
  run_cmd
      ->add_option("--goal-arrive-deg", a->goal_arrive_deg,
                   "... and its rotation within this angle (0: not checked)")
      ->check(CLI::Range(0.0, 180.0))
      ->capture_default_str();
  return [a, scan_cmd, run_cmd]() -> int {
    if (!scan_cmd->parsed() && !run_cmd->parsed()) return -1;
    std::signal(SIGTERM, onSignal);
    std::signal(SIGINT, onSignal);
    const model::RobotModel model = model::RobotModel::panda();
    ReconstructionClient client(a->server.resolve());
    client.waitUntilServing(a->retry_s);
    std::unique_ptr<bus::CanTransport> bus;
    ScanOutcome s = scan(*a, client, model, bus);
    nlohmann::json summary = {{"scan", s.summary}};
    int rc = 0;
    if (run_cmd->parsed()) {
      const rpb::Job job = reconstructOnServer(client, s.scan_id, a->job.options(), 7200, a->out);
      summary["reconstruction"] = {{"job_id", job.job_id()},
                                   {"train_s", job.summary().train_s()},
                                   {"total_s", job.summary().total_s()},
                                   {"train_psnr_db", job.summary().train_psnr_db()},
                                   {"mesh_triangles", job.summary().mesh_triangles()}};
      const EsdfMap map(readDenseGrid(std::filesystem::path(a->out) / "esdf.esdf"));
      if (!bus) bus = bus::openTransport(a->can);
      nlohmann::json reaches = nlohmann::json::array();
      for (const std::string& text : a->goals) {
        const std::vector<double> g = parseNumberList(text, "--goal");
        if (g.size() != 3 && g.size() != 4)
          throw std::invalid_argument("--goal: expected x,y,z or x,y,z,yaw");
        BusReachOptions ro;
        ro.steps = a->goal_steps;
        ro.arrive_m = a->goal_arrive_mm / 1000;
        ro.arrive_deg = a->goal_arrive_deg;
        ro.safe_z_m = map.topZ() + 0.12;
        ro.seed = a->seed;
        MppiOptions mppi;
        mppi.particles = a->particles;
        const BusReachResult r = runBusReach(
            *bus, model, map, mppi, gripperDownPose({g[0], g[1], g[2]}, g.size() == 4 ? g[3] : 0.0),
            ro, g_stop);
        spdlog::info("goal {}: completed={} goal_error_cm={:.3f} steps={}{}", text, r.completed,
                     100 * r.goal_error_m, r.steps, r.arrived ? " (arrived)" : "");
        reaches.push_back(
            {{"goal", text},
             {"completed", r.completed},
             {"arrived", r.arrived},
             {"steps", r.steps},
             {"stop_reason", r.stop_reason},
             {"goal_error_cm", 100 * r.goal_error_m},
             {"q_final_rad",
              std::vector<double>(r.q_final.data(), r.q_final.data() + r.q_final.size())}});
        if (!r.completed) rc = 3;
      }
      summary["reaches"] = reaches;
    }
    if (!a->json.empty()) std::ofstream(a->json) << summary.dump(2) << "\n";
    return rc;
  };
}

}  // namespace ngpmpc::robot
