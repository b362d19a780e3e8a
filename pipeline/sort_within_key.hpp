/// @file pipeline/sort_within_key.hpp
/// @brief Orders the values of one key before they are reduced (ordered reducers). Host
///        compilers and nvcc: the CUDA backend's on-device reduce orders a pixel's fragments
///        with the same code.
#pragma once

#include <cstddef>

#if defined(__CUDACC__)
#  define VX_PIPELINE_HD __host__ __device__
#else
#  define VX_PIPELINE_HD
#endif

namespace vx::pipeline {

/// Stable insertion sort of v[0, n) by before(a, b): keys hold few values (one per brick a ray
/// crosses), where it beats any other sort.
template <class V, class Before>
VX_PIPELINE_HD inline void sortWithinKey(V* v, std::size_t n, const Before& before)
{
    for (std::size_t i = 1; i < n; ++i) {
        const V x = v[i];
        std::size_t j = i;
        while (j > 0 && before(x, v[j - 1])) {
            v[j] = v[j - 1];
            --j;
        }
        v[j] = x;
    }
}

} // namespace vx::pipeline
