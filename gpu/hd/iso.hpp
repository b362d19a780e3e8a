/// @file gpu/hd/iso.hpp
/// @brief Isosurfaces (--mode iso --iso V[,V2,...]): for each value, the first place along the
///        ray where the field crosses it, refined by bisection between samples, lit, in the
///        transfer function's color and opacity at that value; several semi-transparent
///        surfaces composite front to back. g++ and nvcc.
///
///   IsoFragment (28 bytes)
///   +0  u32 key    pixel y * width + x
///   +4  u32 value  which --iso value (index)
///   +8  f32 t      the crossing, world units past the ray's entry (front-to-back order)
///   +12 f32 r, g, b  premultiplied, lit color of the surface there
///   +24 f32 a        its opacity: the transfer function's at the value
///
/// A crossing is a sign change of field - V between consecutive points of the ray's sample grid
/// (the segment boundaries 0, first, first + dt, ..., L); the brick that owns the first point of
/// such an interval tests it, reading the second from its apron, so every interval is tested by
/// exactly one brick with the same samples whatever the bricks. Bisection then halves the
/// interval kBisections times: the surface's place depends on the step only through whether a
/// crossing is seen (two crossings inside one interval cancel). Each brick keeps its first
/// crossing of each value; the reduce keeps the ray's first of each (front faces only) and
/// composites them by depth. A NaN or infinite sample at either end of an interval hides it.
/// Where the sampler is approximate (the CUDA texture unit, within Sampler::error() of the
/// interpolant), a sample that close to a value is taken again exactly, as are the bisection's
/// and the normal's: the same crossings and surfaces as the CPU's but for float rounding.
/// No early termination across bricks: which crossing is a value's first is only known at the
/// reduce, so a brick cannot tell that it is hidden.
#pragma once

#include <cmath>
#include <cstdint>
#include <type_traits>

#include "gpu/hd/config.hpp"
#include "gpu/hd/lighting.hpp"
#include "gpu/hd/raycast.hpp"
#include "gpu/hd/technique.hpp"

namespace vx::hd {

inline constexpr int kMaxIsoValues = 8;

struct alignas(4) IsoFragment {
    std::uint32_t key;
    std::uint32_t value;
    float t;
    float r, g, b, a;
};
static_assert(std::is_trivially_copyable_v<IsoFragment> && sizeof(IsoFragment) == 28);

struct Iso {
    static constexpr const char* kName = "iso";
    static constexpr const char* kSummary = "isosurfaces at the --iso values, lit, in the transfer function's color and opacity there";
    using Fragment = IsoFragment;
    static constexpr SampleAt kSamples = SampleAt::Boundaries;
    static constexpr bool kOrdered = true, kTerminates = false, kOpacitySkips = false, kPreintegrates = false;
    static constexpr int kMaxFragments = kMaxIsoValues;
    /// Halvings of a crossing's interval: 2^-16 of the step, well under 1e-3 voxel at 4 voxels.
    static constexpr int kBisections = 16;

    float values[kMaxIsoValues] = {};
    int count = 0;
    Lighting lighting;
    bool shade = true; ///< false: the surfaces in the transfer function's flat color

    template <class T>
    struct Partial {
        unsigned found; ///< bit k: a crossing of values[k]
        T t[kMaxIsoValues];
        T rgba[kMaxIsoValues][4];
    };
    template <class T>
    struct Pixel {
        T r, g, b, a;
    };

    template <class T>
    VX_HD_INLINE Partial<T> start() const
    {
        Partial<T> p;
        p.found = 0;
        return p;
    }

    template <class T, class Sampler, class Classifier>
    VX_HD_INLINE void march(const RaySetup<T>& ray, const RaySpan<T>& s, const Sampler& sample, const MarchParams<T, Classifier>& m,
                            const MacroCells*, Partial<T>& p, long& taken) const
    {
        const ShadeContext<T> light{lighting, m.light, viewDirection(ray.dir, m.invSpacing), m.invSpacing, ray.extent, T(sample.voxel())};
        const unsigned all = (1u << count) - 1u;
        T u0 = s.boundary(s.a);
        T f0 = decisive(sample, ray.at(u0));
        long evaluated = 1;
        for (int i = s.a; i <= s.b && i < s.n && p.found != all; ++i) {
            const T u1 = s.boundary(i + 1);
            const T f1 = decisive(sample, ray.at(u1));
            ++evaluated;
            if (finiteValue(f0) && finiteValue(f1)) {
                for (int k = 0; k < count; ++k) {
                    const T v = T(values[k]);
                    if ((p.found >> k) & 1u || (f0 < v) == (f1 < v)) continue;
                    const T u = refine(ray, sample, v, u0, f0, u1, evaluated);
                    p.found |= 1u << k;
                    p.t[k] = u;
                    surface(ray, sample, m, light, v, u, p.rgba[k]);
                }
            }
            u0 = u1;
            f0 = f1;
        }
        taken += evaluated;
    }

    VX_HD_INLINE int fragments(const Partial<float>& p, std::uint32_t key, const RaySpan<float>&, Fragment* out) const
    {
        int n = 0;
        for (int k = 0; k < count; ++k)
            if ((p.found >> k) & 1u) out[n++] = {key, std::uint32_t(k), p.t[k], p.rgba[k][0], p.rgba[k][1], p.rgba[k][2], p.rgba[k][3]};
        return n;
    }
    VX_HD_INLINE static bool before(const Fragment& x, const Fragment& y) { return x.t < y.t || (x.t == y.t && x.value < y.value); }
    /// The first crossing of each value, front to back.
    VX_HD_INLINE Pixel<float> reduce(const Fragment* fs, unsigned n) const
    {
        float r = 0, g = 0, b = 0, tr = 1;
        unsigned seen = 0;
        for (unsigned i = 0; i < n; ++i) {
            const Fragment& f = fs[i];
            if ((seen >> f.value) & 1u) continue;
            seen |= 1u << f.value;
            r += tr * f.r;
            g += tr * f.g;
            b += tr * f.b;
            tr *= 1.0f - f.a;
        }
        return {r, g, b, 1.0f - tr};
    }
    template <class T>
    VX_HD_INLINE Pixel<T> resolve(const Partial<T>& p) const
    {
        unsigned left = p.found;
        T r = 0, g = 0, b = 0, tr = 1;
        while (left) { // front to back
            int k = -1;
            for (int j = 0; j < count; ++j)
                if (((left >> j) & 1u) && (k < 0 || p.t[j] < p.t[k])) k = j;
            left &= ~(1u << k);
            r += tr * p.rgba[k][0];
            g += tr * p.rgba[k][1];
            b += tr * p.rgba[k][2];
            tr *= T(1) - p.rgba[k][3];
        }
        return {r, g, b, T(1) - tr};
    }
    template <class T, class Classifier>
    VX_HD_INLINE void stitch(const Pixel<T>& p, const Classifier&, T rgba[4]) const
    {
        rgba[0] = p.r, rgba[1] = p.g, rgba[2] = p.b, rgba[3] = p.a;
    }

    /// An interval reaches one step past the brick's last owned point; trilinear interpolation
    /// and the gradient probes read two voxels further.
    int apronVoxels(double step) const { return int(std::ceil(step)) + 2; }
    /// Only a brick whose values span an iso value of some opacity can hold one of its surfaces.
    template <class AnyOpacity>
    bool shows(float lo, float hi, const AnyOpacity& anyOpacity) const
    {
        for (int k = 0; k < count; ++k)
            if (lo <= values[k] && values[k] <= hi && anyOpacity(values[k], values[k])) return true;
        return false;
    }
    /// What is wrong with the parameters, or nullptr.
    const char* invalid() const
    {
        if (count < 1 || count > kMaxIsoValues) return "--mode iso needs --iso V[,V2,...] (1 to 8 values)";
        for (int k = 0; k < count; ++k)
            if (!finiteValue(values[k])) return "--iso values must be finite";
        return nullptr;
    }
    /// Values in data units follow the samples when the renderer scales them (a power of two).
    void scaleValues(float s)
    {
        for (int k = 0; k < count; ++k) values[k] *= s;
    }

private:
    /// The sample at x, exact where an approximate one could fall on the wrong side of a value.
    template <class T, class Sampler>
    VX_HD_INLINE T decisive(const Sampler& sample, const Vec3<T>& x) const
    {
        const T f = sample(x);
        if (sample.error() > 0.0f) {
            const T e = T(sample.error());
            for (int k = 0; k < count; ++k)
                if (f - T(values[k]) <= e && T(values[k]) - f <= e) return sample.exact(x);
        }
        return f;
    }
    /// The crossing of v in [u0, u1] (f0: the field at u0, on the other side of v than at u1).
    template <class T, class Sampler>
    VX_HD_INLINE static T refine(const RaySetup<T>& ray, const Sampler& sample, T v, T u0, T f0, T u1, long& evaluated)
    {
        T lo = u0, hi = u1;
        const bool below = f0 < v;
        for (int it = 0; it < kBisections; ++it) {
            const T mid = T(0.5) * (lo + hi);
            const T f = sample.exact(ray.at(mid));
            ++evaluated;
            if (!finiteValue(f)) break;
            if ((f < v) == below) lo = mid;
            else hi = mid;
        }
        return T(0.5) * (lo + hi);
    }
    /// The surface's premultiplied color at u: the transfer function's color and opacity at v,
    /// lit with the field's gradient there.
    template <class T, class Sampler, class Classifier>
    VX_HD_INLINE void surface(const RaySetup<T>& ray, const Sampler& sample, const MarchParams<T, Classifier>& m,
                              const ShadeContext<T>& light, T v, T u, T rgba[4]) const
    {
        T rgb[3], aStep, aUnit;
        m.tf.classify(v, rgb, aStep, aUnit);
        if (shade) light(rgb, Exact<Sampler>{sample}, ray.at(u));
        const T a = clampv(aUnit, T(0), T(1));
        rgba[0] = rgb[0] * a, rgba[1] = rgb[1] * a, rgba[2] = rgb[2] * a, rgba[3] = a;
    }
};

} // namespace vx::hd
