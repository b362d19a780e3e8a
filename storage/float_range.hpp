/// @file storage/float_range.hpp
/// @brief Min and max of a float array, vectorized: the scans behind value ranges, chunk
///        statistics and their checks.
#pragma once

#include <cmath>
#include <cstddef>
#include <limits>
#include <utility>

namespace vx::storage {

/// Min and max of v[0, count): with kFiniteOnly of its finite values (NaN and +-inf left
/// out), else NaN drops out of both comparisons and infinities count. (+inf, -inf) when
/// nothing counts.
///
/// Kept in 32 independent lanes, which the compiler vectorizes: it vectorizes no single
/// min/max chain without -ffast-math, and the scalar chain is latency-bound (a 1 MiB chunk
/// took 0.49 ms on the GPU machine's host, 0.146 ms on the development VM; 0.013 ms in lanes).
template <bool kFiniteOnly>
std::pair<float, float> floatRange(const float* v, std::size_t count) noexcept
{
    constexpr float kInf = std::numeric_limits<float>::infinity();
    constexpr std::size_t kLanes = 32;
    const auto take = [](float x, float& lo, float& hi) {
        const bool counts = !kFiniteOnly || std::fabs(x) <= std::numeric_limits<float>::max(); // false for NaN, +-inf
        lo = counts && x < lo ? x : lo;
        hi = counts && x > hi ? x : hi;
    };
    float lanesLo[kLanes], lanesHi[kLanes];
    for (std::size_t k = 0; k < kLanes; ++k) lanesLo[k] = kInf, lanesHi[k] = -kInf;
    std::size_t i = 0;
    for (; i + kLanes <= count; i += kLanes)
        for (std::size_t k = 0; k < kLanes; ++k) take(v[i + k], lanesLo[k], lanesHi[k]);
    float lo = kInf, hi = -kInf;
    for (; i < count; ++i) take(v[i], lo, hi);
    for (std::size_t k = 0; k < kLanes; ++k) {
        lo = lanesLo[k] < lo ? lanesLo[k] : lo;
        hi = lanesHi[k] > hi ? lanesHi[k] : hi;
    }
    return {lo, hi};
}

} // namespace vx::storage
