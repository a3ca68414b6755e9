#include "ngpmpc/common/embree_device.h"

#include <stdexcept>
#include <string>

namespace ngpmpc {

RTCDevice embreeDevice() {
  static RTCDevice device = [] {
    RTCDevice d = rtcNewDevice(nullptr);
    if (!d) throw std::runtime_error("Embree: cannot create a device (rtcNewDevice failed)");
    return d;
  }();
  return device;
}

void checkEmbree(const char* what) {
  const RTCError err = rtcGetDeviceError(embreeDevice());
  if (err != RTC_ERROR_NONE)
    throw std::runtime_error(std::string("Embree error ") + std::to_string(int(err)) + " in " +
                             what);
}

}  // namespace ngpmpc
