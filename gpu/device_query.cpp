#include "gpu/device.hpp"

#include "gpu/caster.hpp"
#include "pipeline/error.hpp"

namespace vx::gpu {

#if !defined(VX_HAVE_CUDA)
bool builtWithCuda() noexcept { return false; }

std::vector<DeviceInfo> cudaDevices(std::string* why)
{
    if (why) *why = "this build has no CUDA backend (configure with VOXSTREAM_CUDA=ON)";
    return {};
}

std::unique_ptr<Caster> makeCudaCaster(const CasterConfig&)
{
    throw Error("this voxstream was built without CUDA (VOXSTREAM_CUDA=OFF)");
}
#else
bool builtWithCuda() noexcept { return true; }
// cudaDevices() lives in cuda/device.cu.
#endif

} // namespace vx::gpu
