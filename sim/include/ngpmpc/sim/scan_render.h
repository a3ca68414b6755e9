#pragma once
// Renders a synthetic scan of a scene to a folder in instant-ngp / nerfstudio form: the
// `ngpmpc render` command. Everything is reproducible from the seed, whatever the thread count.

#include <filesystem>
#include <string>

#include "ngpmpc/common/camera.h"
#include "ngpmpc/sim/renderer.h"
#include "ngpmpc/sim/scene.h"

namespace ngpmpc {
class Progress;
}

namespace ngpmpc::sim {

enum class ScanProfile {
  kClean,      ///< exact poses, noiseless PNG images
  kRealistic,  ///< poses with forward-kinematics and hand-eye errors; noisy, blurred, JPEG images
  /// The realistic profile's sensor plus what a real wrist camera adds (docs/RENDER_PROFILES.md):
  /// highlights, soft shadows, ambient occlusion, lens distortion, vignetting, motion blur,
  /// exposure and white-balance drift, encoder offsets and a larger hand-eye error.
  kHard,
};

/// The hard profile's effects and their magnitudes (1 sigma unless stated).
struct HardProfileOptions {
  double k1 = -0.10, k2 = 0.03;   ///< lens distortion, when the camera has none of its own
  double vignetting = 0.35;       ///< brightness lost at the image corners (cos-like falloff)
  double light_radius_deg = 4.0;  ///< key light's angular radius (soft shadows)
  int shadow_samples = 2;         ///< per colour sample; sub-frames average them further
  int ao_samples = 2;             ///< ambient-occlusion rays per colour sample
  double ao_distance_m = 0.05;
  double specular_floor = 0.15;  ///< every object at least this glossy
  int blur_subframes = 4;        ///< renders averaged over the exposure (with 2 x 2 pixel jitter)
  double blur_translation_m = 0.004;  ///< camera travel during the exposure, towards the next view
  double blur_rotation_deg = 0.4;     ///< at most this much turn during the exposure
  double exposure_drift = 0.06;       ///< log-gain step of an AR(1) walk (0.9) between frames
  double white_balance_drift = 0.02;  ///< per-channel log-gain step of the same kind
  double hand_eye_translation_m = 0.003;  ///< constant over the scan (magnitude)
  double hand_eye_rotation_deg = 0.3;     ///< constant over the scan (magnitude)
  double encoder_offset_deg = 0.03;       ///< per joint, constant over the scan
};

struct ScanRenderOptions {
  ScanProfile profile = ScanProfile::kClean;
  std::string trajectory = "wrist";  ///< "wrist" or "orbit"
  int views = 120;
  CameraIntrinsics camera = CameraIntrinsics::fromFov(640, 480, 65.0);
  bool write_depth = false;       ///< depth/NNNN.png, uint16 millimetres (0 = no surface)
  bool write_true_poses = false;  ///< transforms_true.json with the exact poses
  uint32_t seed = 1;
  RenderOptions render;
  // Realistic-profile magnitudes (1 sigma unless stated).
  double hand_eye_translation_m = 0.0015;  ///< constant over the scan (magnitude)
  double hand_eye_rotation_deg = 0.15;     ///< constant over the scan (magnitude)
  double fk_translation_m = 0.0008;        ///< per frame, per axis
  double fk_rotation_deg = 0.08;           ///< per frame, per axis
  int jpeg_quality = 90;
  HardProfileOptions hard;
};

struct ScanRenderSummary {
  int frames = 0;
  double seconds = 0;
  double rays_per_second = 0;
  double mean_translation_error_m = 0;  ///< of the written poses against the true ones
  double mean_rotation_error_deg = 0;
  int ik_failures = 0;  ///< hard profile: views whose arm pose IK could not find (no offsets)
};

/// Writes `out_dir`/transforms.json, images/ and on request depth/ and transforms_true.json.
/// Throws std::runtime_error on invalid options or an unwritable folder.
ScanRenderSummary renderScan(const Scene& scene, const ScanRenderOptions& options,
                             const std::filesystem::path& out_dir, Progress* progress = nullptr);

/// The realistic profile's sensor effects on a linear image (auto-exposure wander, slight blur,
/// shot and read noise), reproducible from the seed.
cv::Mat sensorEffects(const cv::Mat& rgb_linear, uint64_t seed);
/// Linear [0, 1] RGB float image to 8-bit sRGB in OpenCV's BGR order.
cv::Mat linearToSrgb8(const cv::Mat& rgb_linear);

}  // namespace ngpmpc::sim
