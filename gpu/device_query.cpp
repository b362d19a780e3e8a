#include "gpu/device.hpp"

namespace vx::gpu {

#if !defined(VX_HAVE_CUDA)
bool builtWithCuda() noexcept { return false; }

std::vector<DeviceInfo> cudaDevices(std::string* why)
{
    if (why) *why = "this build has no CUDA backend (configure with VOXSTREAM_CUDA=ON)";
    return {};
}
#else
bool builtWithCuda() noexcept { return true; }
// cudaDevices() lives in cuda/device.cu.
#endif

} // namespace vx::gpu
