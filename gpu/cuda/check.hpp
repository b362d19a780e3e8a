/// @file gpu/cuda/check.hpp
/// @brief Checked CUDA calls (STYLE.md habit 4): VX_CUDA_CHECK keeps the returned code, the
///        expression, file and line, and throws vx::gpu::CudaError; VX_CUDA_WARN is the
///        nothrow twin for destructors. nvcc and host compilers that see cuda_runtime.h.
#pragma once

#include <cstdio>
#include <string>

#include <cuda_runtime.h>

#include "pipeline/error.hpp"

namespace vx::gpu {

class CudaError : public Error {
public:
    CudaError(cudaError_t code, const char* expr, const char* file, int line)
        : Error(std::string("CUDA: ") + expr + ": " + cudaGetErrorName(code) + " (" + cudaGetErrorString(code) + ") at " +
                file + ":" + std::to_string(line)),
          m_code(code)
    {
    }
    cudaError_t code() const noexcept { return m_code; }

private:
    cudaError_t m_code;
};

inline void cudaCheck(cudaError_t code, const char* expr, const char* file, int line)
{
    if (code != cudaSuccess) throw CudaError(code, expr, file, line);
}

inline void cudaWarn(cudaError_t code, const char* expr, const char* file, int line) noexcept
{
    if (code != cudaSuccess)
        std::fprintf(stderr, "voxstream: warning: CUDA: %s: %s at %s:%d\n", expr, cudaGetErrorString(code), file, line);
}

} // namespace vx::gpu

#define VX_CUDA_CHECK(expr) ::vx::gpu::cudaCheck((expr), #expr, __FILE__, __LINE__)
#define VX_CUDA_WARN(expr) ::vx::gpu::cudaWarn((expr), #expr, __FILE__, __LINE__)
/// After every launch: launch-configuration errors come back here, execution errors at the
/// next synchronizing call (also checked).
#define VX_CUDA_CHECK_LAUNCH(what) ::vx::gpu::cudaCheck(cudaGetLastError(), what, __FILE__, __LINE__)
