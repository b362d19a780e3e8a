/// @file gpu/hd/mip.hpp
/// @brief Maximum intensity projection (--mode mip): the largest value along the ray, shown in
///        the transfer function's color at that value, opaque. g++ and nvcc.
///
///   MipFragment (8 bytes)
///   +0 u32 key    pixel y * width + x
///   +4 f32 value  largest sample of the brick's part of the ray
///
/// Samples are the segment boundaries (0, first, first + dt, ..., L), so a voxel at a whole
/// number of steps from the entry face is sampled exactly. NaN and +-Inf samples are skipped.
#pragma once

#include <cstdint>
#include <cstring>
#include <type_traits>

#include "gpu/hd/config.hpp"
#include "gpu/hd/raycast.hpp"
#include "gpu/hd/technique.hpp"

namespace vx::hd {

struct alignas(8) MipFragment {
    std::uint32_t key;
    float value;
};
static_assert(std::is_trivially_copyable_v<MipFragment> && sizeof(MipFragment) == 8);

/// Maximum over the owned sample points [a, b] (NaN and +-Inf skipped). Returns false if
/// every sample was.
template <class T, class Sampler, class PointU>
VX_HD_INLINE bool marchMip(const RaySetup<T>& r, int a, int b, const Sampler& sample, PointU pointU, T& best)
{
    bool any = false;
    for (int i = a; i <= b; ++i) {
        const T v = sample(r.at(pointU(i)));
        if (!finiteValue(v)) continue;
        if (!any || v > best) best = v;
        any = true;
    }
    return any;
}

struct Mip {
    static constexpr const char* kName = "mip";
    static constexpr const char* kSummary = "maximum intensity projection";
    using Fragment = MipFragment;
    static constexpr SampleAt kSamples = SampleAt::Boundaries;
    static constexpr bool kOrdered = false, kTerminates = false, kOpacitySkips = false, kPreintegrates = false;
    static constexpr int kMaxFragments = 1; ///< fragments a brick makes of one ray

    template <class T>
    struct Partial {
        T best;
        bool any; ///< some sample was finite
    };
    template <class T>
    struct Pixel {
        T value;
        std::uint32_t hit;
    };

    template <class T>
    VX_HD_INLINE Partial<T> start() const
    {
        return {T(0), false};
    }
    template <class T, class Sampler, class Classifier>
    VX_HD_INLINE void march(const RaySetup<T>& ray, const RaySpan<T>& s, const Sampler& sample, const MarchParams<T, Classifier>&,
                            const MacroCells*, Partial<T>& p, long& taken) const
    {
        taken += s.b - s.a + 1;
        p.any = marchMip(ray, s.a, s.b, sample, [&](int i) { return s.boundary(i); }, p.best);
    }
    VX_HD_INLINE int fragments(const Partial<float>& p, std::uint32_t key, const RaySpan<float>&, Fragment* out) const
    {
        if (!p.any) return 0;
        *out = {key, p.best};
        return 1;
    }
    /// On the device (--reduce-on gpu) a pixel's fragments fold into one word by atomicMax of
    /// foldKey, an order-preserving map of the value that no finite value sends to 0 (0: no
    /// fragment), so none is stored or sorted; unfold gives the pixel back.
    static constexpr bool kFolds = true;
    VX_HD_INLINE static std::uint32_t foldKey(const Fragment& f)
    {
        std::uint32_t u;
        std::memcpy(&u, &f.value, sizeof u);
        return (u & 0x80000000u) ? ~u : (u | 0x80000000u);
    }
    VX_HD_INLINE Pixel<float> unfold(std::uint32_t key) const
    {
        if (key == 0) return {0, 0};
        const std::uint32_t u = (key & 0x80000000u) ? (key & 0x7FFFFFFFu) : ~key;
        float v;
        std::memcpy(&v, &u, sizeof v);
        return {v, 1};
    }
    VX_HD_INLINE Pixel<float> reduce(const Fragment* fs, unsigned n) const
    {
        float best = fs[0].value;
        for (unsigned i = 0; i < n; ++i) best = maxv(best, fs[i].value);
        return {best, 1};
    }
    template <class T>
    VX_HD_INLINE Pixel<T> resolve(const Partial<T>& p) const
    {
        return {p.best, p.any ? 1u : 0u};
    }
    template <class T, class Classifier>
    VX_HD_INLINE void stitch(const Pixel<T>& p, const Classifier& tf, T rgba[4]) const
    {
        if (!p.hit) {
            rgba[0] = rgba[1] = rgba[2] = rgba[3] = T(0);
            return;
        }
        T aStep, aUnit;
        tf.classify(p.value, rgba, aStep, aUnit);
        rgba[3] = T(1);
    }
};

} // namespace vx::hd
