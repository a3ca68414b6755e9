#pragma once
// A wrist scan over the joint bus: the arm visits the planned viewpoints (MPPI over the bus on the
// conservative prior map), captures a frame at each once at rest, takes the camera pose from
// forward kinematics of the measured joints and the configured hand-eye transform, and streams
// the frames to the reconstruction server while it moves on. A server that goes away is retried
// with backoff; the upload resumes from what the server has acknowledged, so no frame is sent
// twice once it is stored.

#include <atomic>
#include <functional>
#include <string>
#include <vector>

#include "ngpmpc/bus/can_transport.h"
#include "ngpmpc/model/robot_model.h"
#include "ngpmpc/robot/camera/camera_source.h"
#include "ngpmpc/robot/esdf_map.h"
#include "ngpmpc/robot/mppi.h"
#include "ngpmpc/robot/reconstruction_client.h"
#include "ngpmpc/robot/scan_planner.h"

namespace ngpmpc::robot {

struct ScanSessionOptions {
  Eigen::Isometry3d T_tcp_camera = ScanPlanOptions::defaultHandEye();  ///< configured hand-eye
  MppiOptions mppi;
  int reach_steps = 150;  ///< control steps per move between viewpoints, at most
  /// A move ends early once the tool point has stayed within arrive_m of its view and the
  /// tool's rotation within arrive_deg of the view's for 5 control steps (arrive_m 0: every
  /// move runs reach_steps).
  double arrive_m = 0.002;
  double arrive_deg = 5;
  /// Draw each move also towards an IK solution for its view, solved from where the arm is.
  bool joint_hints = true;
  double rate_hz = 50;
  double settle_s = 0.15;  ///< after the move, before the capture
  int jpeg_quality = 92;
  double upload_retry_s = 300;  ///< how long an unreachable server is retried
  uint64_t seed = 1;
};

struct ScanSessionResult {
  std::string scan_id;
  int views_planned = 0, views_reached = 0, frames_captured = 0;
  int frames_stored = 0;    ///< acknowledged as newly stored
  int frames_repeated = 0;  ///< acknowledged as already stored (sent again after a lost ack)
  int upload_retries = 0;
  double max_goal_error_m = 0;  ///< of the moves, tool position
  struct Move {
    int steps = 0;         ///< control steps it took
    bool arrived = false;  ///< ended at its view before reach_steps
    double error_m = 0;    ///< tool position from the view, at rest
    double error_deg = 0;  ///< tool rotation from the view's, at rest
  };
  std::vector<Move> moves;  ///< of the views reached, in order
  double seconds = 0;
};

/// The arm's joint positions from the bus (waits up to timeout_s for a state of every joint).
Eigen::VectorXd readJointPositions(bus::CanTransport& bus, const model::RobotModel& model,
                                   double timeout_s);

/// A conservative prior map for moving before the scene is known: the table (everything below
/// its top) and the whole workspace box are solid.
DenseGrid priorEsdf(const Eigen::AlignedBox3d& workspace, double table_top_z, double voxel_m = 0.02,
                    double padding_m = 0.5);

/// Runs the scan. `arm_at(q)` is called with the measured joint positions before each capture
/// (a simulated camera renders from them). Throws on a bus failure or a refused upload.
ScanSessionResult runScanSession(bus::CanTransport& bus, const model::RobotModel& model,
                                 CameraSource& camera,
                                 const std::function<void(const Eigen::VectorXd&)>& arm_at,
                                 ReconstructionClient& client, const std::string& scan_id,
                                 const ScanPlan& plan, const EsdfMap& prior,
                                 const ScanSessionOptions& options, const std::atomic<bool>& stop,
                                 const std::function<void(const std::string&)>& log = {});

}  // namespace ngpmpc::robot
