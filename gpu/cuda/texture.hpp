/// @file gpu/cuda/texture.hpp
/// @brief The one texture setup the CUDA Map stage samples bricks through (and the ceiling
///        benchmark measures): a float 3D array, unnormalized texel coordinates, clamped,
///        hardware trilinear filtering. nvcc and host compilers that see cuda_runtime.h.
#pragma once

#include <cuda_runtime.h>

#include "gpu/cuda/check.hpp"

namespace vx::gpu {

/// A texture object over `array`; the caller destroys it (cudaDestroyTextureObject) before the array.
/// @throw vx::gpu::CudaError
inline cudaTextureObject_t linearTexture(cudaArray_t array)
{
    cudaResourceDesc res{};
    res.resType = cudaResourceTypeArray;
    res.res.array.array = array;
    cudaTextureDesc td{};
    for (auto& m : td.addressMode) m = cudaAddressModeClamp;
    td.filterMode = cudaFilterModeLinear;
    td.readMode = cudaReadModeElementType;
    td.normalizedCoords = 0;
    cudaTextureObject_t tex = 0;
    VX_CUDA_CHECK(cudaCreateTextureObject(&tex, &res, &td, nullptr));
    return tex;
}

} // namespace vx::gpu
