#pragma once
// The process-wide Embree device (Embree devices are thread-safe and costly to create).

#include <embree3/rtcore.h>

#include <Eigen/Core>

namespace ngpmpc {

/// Created on first use; errors from Embree are reported as std::runtime_error when a scene
/// is committed (see checkEmbree).
RTCDevice embreeDevice();
/// Throws std::runtime_error with Embree's last error for `what`, if there is one.
void checkEmbree(const char* what);

/// A single ray from `o` along `d` (not normalised here) over [t_near, t_far], every mask bit
/// set, for rtcIntersect1 (with no hit recorded yet) or, through its `.ray`, rtcOccluded1.
RTCRayHit embreeRay(const Eigen::Vector3f& o, const Eigen::Vector3f& d, float t_near, float t_far);

}  // namespace ngpmpc
