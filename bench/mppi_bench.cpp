// MPPI controller step time (p50, p99, max over closed-loop steps) at the default particle count
// and at twice it, on the ground-truth ESDF of bundled scene 1; and forward-kinematics throughput.
// Usage: mppi_bench [STEPS]   (default 5000)

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <random>

#include "bench_util.h"
#include "ngpmpc/robot/mppi.h"
#include "ngpmpc/sim/control_eval.h"
#include "ngpmpc/sim/simulated_arm.h"

int main(int argc, char** argv) {
  using namespace ngpmpc;
  const int steps = argc > 1 ? std::max(10, std::atoi(argv[1])) : 5000;
  bench::printMachine("mppi_bench: MPPI step time in closed loop, Panda, tabletop-1 ground truth");
  const model::RobotModel model = model::RobotModel::panda();
  const sim::Scene scene =
      sim::loadScene(std::string(NGPMPC_SOURCE_DIR) + "/sim/scenes/tabletop-1.json");
  const sim::GroundTruth truth(scene);
  const Eigen::Vector3d pad = Eigen::Vector3d::Constant(0.05);
  const robot::EsdfMap map(truth.evaluate(
      GridSpec::covering(scene.workspace_min - pad, scene.workspace_max + pad, 0.005)));

  // Forward kinematics throughput (link poses and sphere centres).
  {
    std::vector<Eigen::Isometry3d> poses;
    std::vector<Eigen::Vector3d> centres;
    Eigen::VectorXd q = Eigen::VectorXd::Zero(7);
    const int n = 1000000;
    double sink = 0;
    const double s = bench::seconds([&] {
      for (int i = 0; i < n; ++i) {
        q[i % 7] += 1e-6;
        model.linkPoses(q, &poses);
        model.sphereCentres(poses, &centres);
        sink += centres[5].x();
      }
    });
    std::printf(
        "forward kinematics + %zu sphere centres: %.2f M/s on one thread (%.0f ns each; %g)\n",
        model.spheres().size(), n / s / 1e6, s / n * 1e9, sink > 0 ? 1.0 : 0.0);
  }

  sim::ControlEvalOptions eval;
  std::mt19937_64 rng(3);
  std::vector<sim::AdmissiblePose> poses;
  for (int i = 0; i < 6; ++i) poses.push_back(*sim::drawAdmissiblePose(truth, model, eval, rng));
  std::printf("%-10s %-8s %10s %10s %10s %10s\n", "particles", "horizon", "p50 ms", "p99 ms",
              "max ms", "mean ms");
  for (const int particles : {500, 1000}) {
    robot::MppiOptions o;
    o.particles = particles;
    robot::MppiController c(model, map, o);
    sim::SimulatedArm arm(model, poses[0].q);
    robot::JointCommand cmd{Eigen::VectorXd(7), Eigen::VectorXd(7)};
    std::vector<double> ms;
    ms.reserve(steps);
    for (int s = 0; s < steps; ++s) {
      c.setGoal(poses[1 + (s / 250) % 5].T_base_tcp);  // a new goal every 5 s
      const auto t0 = std::chrono::steady_clock::now();
      c.step(arm.q(), arm.qd(), &cmd);
      ms.push_back(
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      arm.advance(cmd.q, cmd.qd, 0.02);
    }
    double mean = 0;
    for (double m : ms) mean += m / ms.size();
    std::sort(ms.begin(), ms.end());
    std::printf("%-10d %-8d %10.2f %10.2f %10.2f %10.2f\n", particles, o.horizon, ms[ms.size() / 2],
                ms[size_t(0.99 * (ms.size() - 1))], ms.back(), mean);
  }
  return 0;
}
