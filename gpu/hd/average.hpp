/// @file gpu/hd/average.hpp
/// @brief Average intensity projection (--mode average, napari's "average"): the mean value
///        along the ray inside the volume, shown in the transfer function's color at that
///        value, opaque. g++ and nvcc.
///
///   AverageFragment (16 bytes)
///   +0  u32 key     pixel y * width + x
///   +4  u32 seq     first owned segment index (the order the sums are added in)
///   +8  f32 sum     integral of the value over the brick's part of the ray (world units)
///   +12 f32 length  length of that part over which the value was finite
///
/// The mean is a length-weighted one: each segment's midpoint value counts with the segment's
/// length, so the partial end segments weigh what they cover and the mean does not depend on
/// where the grid cuts the ray. NaN and +-Inf samples are left out with their length.
/// Fragments are summed front to back (kOrdered), so a pixel's float sums always run in the
/// same order: the image does not depend on which brick finishes first.
#pragma once

#include <cstdint>
#include <type_traits>

#include "gpu/hd/config.hpp"
#include "gpu/hd/raycast.hpp"
#include "gpu/hd/technique.hpp"

namespace vx::hd {

struct alignas(8) AverageFragment {
    std::uint32_t key;
    std::uint32_t seq;
    float sum, length;
};
static_assert(std::is_trivially_copyable_v<AverageFragment> && sizeof(AverageFragment) == 16);

struct Average {
    static constexpr const char* kName = "average";
    static constexpr const char* kSummary = "average intensity projection: the length-weighted mean along the ray";
    using Fragment = AverageFragment;
    static constexpr SampleAt kSamples = SampleAt::Midpoints;
    static constexpr bool kOrdered = true, kTerminates = false, kOpacitySkips = false, kPreintegrates = false;
    static constexpr int kMaxFragments = 1; ///< fragments a brick makes of one ray

    template <class T>
    struct Partial {
        T sum, length;
    };
    template <class T>
    struct Pixel {
        T sum, length;
    };

    template <class T>
    VX_HD_INLINE Partial<T> start() const
    {
        return {T(0), T(0)};
    }
    template <class T, class Sampler, class Classifier>
    VX_HD_INLINE void march(const RaySetup<T>& ray, const RaySpan<T>& s, const Sampler& sample, const MarchParams<T, Classifier>&,
                            const MacroCells*, Partial<T>& p, long& taken) const
    {
        T sum = p.sum, length = p.length;
        for (int i = s.a; i <= s.b; ++i) {
            const T u0 = s.grid.start(i), u1 = s.grid.end(i, s.n, s.length);
            const T v = sample(ray.at(T(0.5) * (u0 + u1)));
            if (!finiteValue(v)) continue;
            sum += v * (u1 - u0);
            length += u1 - u0;
        }
        taken += s.b - s.a + 1;
        p.sum = sum;
        p.length = length;
    }
    VX_HD_INLINE int fragments(const Partial<float>& p, std::uint32_t key, const RaySpan<float>& s, Fragment* out) const
    {
        if (!(p.length > 0.0f)) return 0;
        *out = {key, std::uint32_t(s.a), p.sum, p.length};
        return 1;
    }
    VX_HD_INLINE static bool before(const Fragment& x, const Fragment& y) { return x.seq < y.seq; }
    VX_HD_INLINE Pixel<float> reduce(const Fragment* fs, unsigned n) const
    {
        float sum = 0, length = 0;
        for (unsigned i = 0; i < n; ++i) {
            sum += fs[i].sum;
            length += fs[i].length;
        }
        return {sum, length};
    }
    template <class T>
    VX_HD_INLINE Pixel<T> resolve(const Partial<T>& p) const
    {
        return {p.sum, p.length};
    }
    template <class T, class Classifier>
    VX_HD_INLINE void stitch(const Pixel<T>& p, const Classifier& tf, T rgba[4]) const
    {
        if (!(p.length > T(0))) {
            rgba[0] = rgba[1] = rgba[2] = rgba[3] = T(0);
            return;
        }
        T aStep, aUnit;
        tf.classify(p.sum / p.length, rgba, aStep, aUnit);
        rgba[3] = T(1);
    }
};

} // namespace vx::hd
