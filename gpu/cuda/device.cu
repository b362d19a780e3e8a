// Device enumeration through the CUDA runtime. Every call's status is checked: a missing
// driver or GPU is an answer here (an empty list with the reason), not an error.
#include <cuda_runtime.h>

#include "gpu/device.hpp"

namespace vx::gpu {

std::vector<DeviceInfo> cudaDevices(std::string* why)
{
    std::vector<DeviceInfo> out;
    int count = 0;
    const cudaError_t status = cudaGetDeviceCount(&count);
    if (status != cudaSuccess) {
        if (why) *why = std::string("cudaGetDeviceCount: ") + cudaGetErrorString(status);
        cudaGetLastError(); // clear the sticky-free error so later calls start clean
        return out;
    }
    if (count == 0 && why) *why = "no CUDA device is visible";
    for (int i = 0; i < count; ++i) {
        cudaDeviceProp prop{};
        if (cudaGetDeviceProperties(&prop, i) != cudaSuccess) continue;
        DeviceInfo d;
        d.index = i;
        d.name = prop.name;
        d.major = prop.major;
        d.minor = prop.minor;
        d.totalBytes = prop.totalGlobalMem;
        if (cudaSetDevice(i) == cudaSuccess) {
            size_t freeBytes = 0, totalBytes = 0;
            if (cudaMemGetInfo(&freeBytes, &totalBytes) == cudaSuccess) d.freeBytes = freeBytes;
        }
        out.push_back(d);
    }
    return out;
}

} // namespace vx::gpu
