#pragma once
// The process-wide Embree device (Embree devices are thread-safe and costly to create).

#include <embree3/rtcore.h>

namespace ngpmpc {

/// Created on first use; errors from Embree are reported as std::runtime_error when a scene
/// is committed (see checkEmbree).
RTCDevice embreeDevice();
/// Throws std::runtime_error with Embree's last error for `what`, if there is one.
void checkEmbree(const char* what);

}  // namespace ngpmpc
