/// @file gpu/device.hpp
/// @brief Which CUDA devices this process can use. Host compilers only; callable in every
///        build (a CPU-only build reports no devices and says it was built without CUDA).
#pragma once

#include <cstddef>
#include <string>
#include <vector>

namespace vx::gpu {

struct DeviceInfo {
    int index = 0;
    std::string name;
    int major = 0, minor = 0;   ///< compute capability
    std::size_t totalBytes = 0;
    std::size_t freeBytes = 0;
};

/// True when this binary was built with VOXSTREAM_CUDA.
bool builtWithCuda() noexcept;

/// The visible devices; empty without CUDA, without a driver or without a GPU. The reason
/// for an empty list (driver missing, no device) goes to *why when given.
std::vector<DeviceInfo> cudaDevices(std::string* why = nullptr);

} // namespace vx::gpu
