/// @file gpu/hd/dvr.hpp
/// @brief The emission-absorption technique (--mode dvr): its fragment, its march (midpoint
///        rule or pre-integrated), "over" compositing of a pixel's fragments and its stitch.
///        g++ and nvcc; the CPU's packet loops (stages/cpu/dvr_packet*) repeat marchDvr's
///        arithmetic lane by lane.
///
///   DvrFragment (24 bytes, 8-aligned)
///   +0  u32 key    pixel y * width + x
///   +4  u32 seq    first owned segment index; top bit kTerminated
///   +8  f32 r, g, b  premultiplied color of the piece
///   +20 f32 a        opacity of the piece
///
/// Early termination: a ray stops inside a brick once the brick's own transmittance falls to
/// 1 - ert; the fragment is flagged (kTerminated), and "over" composites a pixel front to back
/// only up to its first flagged fragment, so everything behind it is dropped whether or not
/// it was cast: the image does not depend on timing. What is dropped lies behind a fragment
/// of opacity >= ert: the error is below 1 - ert (none at ert = 1).
#pragma once

#include <cmath>
#include <cstdint>
#include <type_traits>

#include "gpu/hd/config.hpp"
#include "gpu/hd/preintegration.hpp"
#include "gpu/hd/raycast.hpp"
#include "gpu/hd/technique.hpp"

namespace vx::hd {

/// DvrFragment::seq bit: the ray reached ert inside this fragment (segment indices stay below
/// 2^31: the renderer bounds the samples per ray).
inline constexpr std::uint32_t kTerminated = 0x80000000u;

struct alignas(8) DvrFragment {
    std::uint32_t key;
    std::uint32_t seq;
    float r, g, b, a;
};
static_assert(std::is_trivially_copyable_v<DvrFragment> && sizeof(DvrFragment) == 24);

/// No shading: a sample keeps its transfer-function color (the marches' default; the shaded
/// technique passes a ShadeContext, gpu/hd/lighting.hpp).
struct NoShade {
    static constexpr bool kOn = false;
    template <class T, class Sampler>
    VX_HD_INLINE void operator()(T*, const Sampler&, const Vec3<T>&) const
    {
    }
};

/// Front-to-back emission-absorption over the owned segments [a, b] of one ray.
/// out = premultiplied rgb and transmittance T; stops once T <= stopT (early termination;
/// stopT = 1 - ert). Returns the segment index where it stopped, or -1 if it did not;
/// `taken` grows by the number of samples actually evaluated (skipped ones excluded).
///
/// The two end segments of the ray (partial lengths, opacity from pow) are peeled off the
/// loop; interior segments are exactly dt long, sampled at first + (i - 1/2) dt, and lie
/// between two owned samples, hence inside the brick: no clamping, no branches on i. A first
/// segment of a whole step is interior too (SegmentGrid::fullFirstSegment): its sample lies
/// dt / 2 inside the entry face, owned by the brick whose box holds it (tested, as for every
/// segment, on the clamped position); unclamped, a ray grazing the entry face can put it a
/// rounding error outside, where the sampler's clamped cell extrapolates by that error.
/// One end segment k (0 or n - 1) of a ray: the sample at its midpoint, weighted by its true
/// length. Updates acc (premultiplied rgb, transmittance); returns true when the ray stops.
template <class T, class Sampler, class Classifier, class Shade = NoShade>
VX_HD_INLINE bool dvrEndSegment(const RaySetup<T>& r, const SegmentGrid<T>& g, int n, int k, const Sampler& sample,
                                const Classifier& tf, T invUnit, T stopT, T acc[4], const Shade& shade = Shade{})
{
    const T u0 = g.start(k), u1 = g.end(k, n, r.length);
    const Vec3<T> at = r.at(T(0.5) * (u0 + u1));
    const T v = sample(at);
    T rgb[3] = {T(0), T(0), T(0)};
    T alpha = T(0);
    if (finiteValue(v)) { // NaN, +-Inf: transparent
        T aStep, aUnit;
        tf.classify(v, rgb, aStep, aUnit);
        alpha = aUnit >= T(1) ? T(1) : T(1) - std::pow(T(1) - aUnit, (u1 - u0) * invUnit);
        if constexpr (Shade::kOn) {
            if (alpha > T(0)) shade(rgb, sample, at);
        }
    }
    const T w = acc[3] * alpha;
    acc[0] += w * rgb[0];
    acc[1] += w * rgb[1];
    acc[2] += w * rgb[2];
    acc[3] -= w;
    return acc[3] <= stopT;
}

/// How both DVR marches end: segment i, when it is the ray's last (and not also its first) and
/// [a, b] owns it and the ray has not stopped, by the midpoint rule weighted by its true length
/// (dvrEndSegment). Returns the stop index; taken grows by the samples evaluated.
template <class T, class Sampler, class Classifier, class Shade = NoShade>
VX_HD_INLINE int dvrLastSegment(const RaySetup<T>& r, const SegmentGrid<T>& g, int n, int i, int b, const Sampler& sample,
                                const Classifier& tf, T invUnit, T stopT, T out[4], int stopped, long evaluated, long& taken,
                                const Shade& shade = Shade{})
{
    if (stopped < 0 && i <= b && i == n - 1 && i > 0) {
        ++evaluated;
        if (dvrEndSegment(r, g, n, i, sample, tf, invUnit, stopT, out, shade)) stopped = i;
    }
    taken += evaluated;
    return stopped;
}

template <class T, class Sampler, class Classifier, class Shade = NoShade>
VX_HD_INLINE int marchDvr(const RaySetup<T>& ray, const SegmentGrid<T>& grid, int n, int a, int b,
                          const Sampler& sampler, const Classifier& classifier, T invUnit, T stopT, T out[4],
                          long& taken, const MacroCells* cells = nullptr, const Shade& shade = Shade{})
{
    // Local copies: the accumulators stay in registers and no store can alias the inputs.
    const RaySetup<T> r = ray;
    const SegmentGrid<T> g = grid;
    const Sampler sample = sampler;
    const Classifier tf = classifier;
    int stopped = -1;
    int i = a;
    long evaluated = 0;
    if (i == 0 && i <= b && !g.fullFirstSegment(n)) {
        ++evaluated;
        if (dvrEndSegment(r, g, n, 0, sample, tf, invUnit, stopT, out, shade)) stopped = 0;
        ++i;
    }
    T cr = out[0], cg = out[1], cb = out[2], tr = out[3];
    const int interiorEnd = b < n - 1 ? b : n - 2;
    const bool skipping = cells != nullptr && cells->empty != nullptr;
    T checkAt = T(-1); // u from which the macrocell must be looked up again
    for (; stopped < 0 && i <= interiorEnd; ++i) {
        const T u = g.first + (T(i) - T(0.5)) * g.dt;
        const Vec3<T> p{r.enter.x + r.dir.x * u, r.enter.y + r.dir.y * u, r.enter.z + r.dir.z * u};
        if (skipping && u >= checkAt) {
            T exitU;
            if (cells->emptyAt(r, p, u, exitU)) {
                // First sample at or past the exit, less a hair so that rounding never skips
                // a sample of the next cell; at least the next one (progress).
                const T next = std::ceil((exitU - T(1e-4) * g.dt - g.first) / g.dt + T(0.5));
                const int j = next > T(2e9) ? interiorEnd + 1 : int(next);
                i = (j > i + 1 ? j : i + 1) - 1;
                continue;
            }
            checkAt = exitU;
        }
        const T v = sample(p);
        ++evaluated;
        if (!finiteValue(v)) continue;
        T c[4];
        tf.classifyStep(v, c);
        if constexpr (Shade::kOn) {
            if (c[3] > T(0)) shade(c, sample, p);
        }
        const T w = tr * c[3];
        cr += w * c[0];
        cg += w * c[1];
        cb += w * c[2];
        tr -= w;
        if (tr <= stopT) stopped = i;
    }
    out[0] = cr;
    out[1] = cg;
    out[2] = cb;
    out[3] = tr;
    return dvrLastSegment(r, g, n, i, b, sample, tf, invUnit, stopT, out, stopped, evaluated, taken, shade);
}

/// hd::marchDvr with pre-integrated interior segments: the end segments of the ray (partial
/// lengths) keep the midpoint rule (dvrEndSegment with tf); interior segment i composites
/// pre.lookup(value at start(i), value at end(i)). Consecutive segments share an end point,
/// so each interior segment costs one sample, as in marchDvr. A NaN or infinite value at either
/// end makes the segment transparent. Same arguments, stopping rule and return value as marchDvr.
///
/// The brick must hold voxels for the segment ends, up to dt / 2 beyond its owned box (the
/// renderer widens the apron to ceil(step / 2) voxels on every side). No macrocell skipping:
/// a segment's ends may lie in a neighbouring macrocell, and a linear run between two values
/// of two transparent cells need not be transparent.
template <class T, class Sampler, class Classifier>
VX_HD_INLINE int marchDvrPreintegrated(const RaySetup<T>& ray, const SegmentGrid<T>& grid, int n, int a, int b,
                                       const Sampler& sampler, const Classifier& tf, const PreintTable& pre, T invUnit,
                                       T stopT, T out[4], long& taken)
{
    const RaySetup<T> r = ray;
    const SegmentGrid<T> g = grid;
    const Sampler sample = sampler;
    int stopped = -1;
    int i = a;
    long evaluated = 0;
    if (i == 0 && i <= b) {
        ++evaluated;
        if (dvrEndSegment(r, g, n, 0, sample, tf, invUnit, stopT, out)) stopped = 0;
        ++i;
    }
    const int interiorEnd = b < n - 1 ? b : n - 2;
    if (stopped < 0 && i <= interiorEnd) {
        T cr = out[0], cg = out[1], cb = out[2], tr = out[3];
        T front = sample(r.at(g.first + T(i - 1) * g.dt));
        ++evaluated;
        for (; i <= interiorEnd; ++i) {
            const T back = sample(r.at(g.first + T(i) * g.dt));
            ++evaluated;
            if (finiteValue(front) && finiteValue(back)) {
                T c[4];
                pre.lookup(front, back, c);
                cr += tr * c[0];
                cg += tr * c[1];
                cb += tr * c[2];
                tr -= tr * c[3];
                if (tr <= stopT) {
                    stopped = i;
                    front = back;
                    ++i;
                    break;
                }
            }
            front = back;
        }
        out[0] = cr;
        out[1] = cg;
        out[2] = cb;
        out[3] = tr;
    }
    return dvrLastSegment(r, g, n, i, b, sample, tf, invUnit, stopT, out, stopped, evaluated, taken);
}

struct Dvr {
    static constexpr const char* kName = "dvr";
    static constexpr const char* kSummary = "emission-absorption volume rendering";
    using Fragment = DvrFragment;
    static constexpr SampleAt kSamples = SampleAt::Midpoints;
    static constexpr bool kOrdered = true, kTerminates = true, kOpacitySkips = true, kPreintegrates = true;
    static constexpr int kMaxFragments = 1; ///< fragments a brick makes of one ray

    /// Premultiplied rgb and transmittance; the segment where the ray reached ert, or -1.
    template <class T>
    struct Partial {
        T acc[4];
        int stopped;
    };
    /// Premultiplied RGBA.
    template <class T>
    struct Pixel {
        T r, g, b, a;
    };

    template <class T>
    VX_HD_INLINE Partial<T> start() const
    {
        return {{T(0), T(0), T(0), T(1)}, -1};
    }
    template <class T, class Sampler, class Classifier>
    VX_HD_INLINE void march(const RaySetup<T>& ray, const RaySpan<T>& s, const Sampler& sample, const MarchParams<T, Classifier>& m,
                            const MacroCells* cells, Partial<T>& p, long& taken) const
    {
        p.stopped = m.preint.rgba ? marchDvrPreintegrated(ray, s.grid, s.n, s.a, s.b, sample, m.tf, m.preint, m.invUnit, m.stopT, p.acc, taken)
                                  : marchDvr(ray, s.grid, s.n, s.a, s.b, sample, m.tf, m.invUnit, m.stopT, p.acc, taken, cells);
    }
    VX_HD_INLINE int fragments(const Partial<float>& p, std::uint32_t key, const RaySpan<float>& s, Fragment* out) const
    {
        if (!(p.acc[3] < 1.0f)) return 0; // nothing absorbed
        *out = {key, std::uint32_t(s.a) | (p.stopped >= 0 ? kTerminated : 0u), p.acc[0], p.acc[1], p.acc[2], 1.0f - p.acc[3]};
        return 1;
    }
    VX_HD_INLINE static bool before(const Fragment& x, const Fragment& y) { return (x.seq & ~kTerminated) < (y.seq & ~kTerminated); }
    /// Front-to-back "over" of fragments ordered by before(), up to and including the first
    /// in which the ray terminated.
    VX_HD_INLINE Pixel<float> reduce(const Fragment* fs, unsigned n) const
    {
        float r = 0, g = 0, b = 0, t = 1;
        for (unsigned i = 0; i < n; ++i) {
            const Fragment& f = fs[i];
            r += t * f.r;
            g += t * f.g;
            b += t * f.b;
            t *= 1.0f - f.a;
            if (f.seq & kTerminated) break;
        }
        return {r, g, b, 1.0f - t};
    }
    template <class T>
    VX_HD_INLINE Pixel<T> resolve(const Partial<T>& p) const
    {
        return {p.acc[0], p.acc[1], p.acc[2], T(1) - p.acc[3]};
    }
    template <class T, class Classifier>
    VX_HD_INLINE void stitch(const Pixel<T>& p, const Classifier&, T rgba[4]) const
    {
        rgba[0] = p.r, rgba[1] = p.g, rgba[2] = p.b, rgba[3] = p.a;
    }
};

} // namespace vx::hd
