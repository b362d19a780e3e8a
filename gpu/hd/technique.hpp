/// @file gpu/hd/technique.hpp
/// @brief What a rendering technique is, and the per-pixel cast every backend runs for one:
///        a ray's samples owned by a brick (brickSpan), its march and its fragment (castSpan).
///        g++ and nvcc.
///
/// A technique is one way of casting and compositing (DESIGN.md "Techniques"): a small,
/// trivially copyable struct (its parameters, if any, are its members) in one header of
/// gpu/hd/, listed once in gpu/hd/techniques.hpp. The CPU mappers, the CUDA kernels, the
/// reducers and stitch of both backends and the reference are written once over it; nothing
/// else names a technique (DVR alone has a hand-vectorized CPU mapper, stages/cpu/dvr_mapper.hpp,
/// held to this definition bit for bit by the tests). A technique provides:
///
///   kName, kSummary            the --mode name and one line for --help
///   Fragment                   flat record (std::uint32_t key first) a brick's part of a ray becomes
///   kSamples                   SampleAt::Midpoints or SampleAt::Boundaries of the ray's grid
///   kOrdered                   a pixel's fragments reduce front to back (before()), else in any order
///   kTerminates                Partial has `stopped`, the sample where the ray reached ert, or -1:
///                              rays stop there and bricks behind stopped rays are culled
///   kOpacitySkips              samples the transfer function leaves transparent add nothing, so
///                              bricks and macrocells of such values are skipped
///   kPreintegrates             march reads MarchParams::preint (--preintegrate) when it is set
///   Partial<T>, start<T>()     a ray's running result over owned samples, and its start
///   march(ray, span, sampler, MarchParams, cells, partial, taken)
///                              the owned samples [span.a, span.b]; taken += samples evaluated
///   kMaxFragments, fragments(partial, key, span, out) -> count
///                              the brick's fragments of the ray (at most kMaxFragments; 0 when it
///                              adds nothing)
///   before(x, y)               (kOrdered) x composites in front of y
///   Pixel<T>, reduce(fragments, n) -> Pixel<float>   a pixel's fragments (n >= 1; Pixel<T>{} for none)
///   resolve(partial) -> Pixel<T>                      the whole ray's partial as a pixel (the reference)
///   stitch(pixel, classifier, rgba)                   the pixel's premultiplied RGBA
/// and, where the defaults do not fit (stages/technique.hpp):
///   kOption                    the option that selects it when it is not a --mode of its own ("--shade")
///   kDefaultStep               the step it renders at unless told (default 0.5)
///   kFolds, foldKey, unfold    on the device its fragments fold by atomicMax into one word a pixel
///   apronVoxels(step)          voxels every brick needs around its box (default 0): samples or
///                              gradient probes reaching outside it
///   shows(lo, hi, anyOpacity)  whether values in [lo, hi] can show (default: anyOpacity(lo, hi)
///                              with kOpacitySkips, else true); false skips the brick unread
#pragma once

#include <cmath>
#include <cstdint>

#include "gpu/hd/config.hpp"
#include "gpu/hd/frame.hpp"
#include "gpu/hd/raycast.hpp"

namespace vx::hd {

/// Whether a technique's fragments fold on the device into one word per pixel (its kFolds,
/// foldKey and unfold: an order-independent reduce by atomicMax), else they are sorted there.
template <class Tech, class = void>
struct FoldsOnDevice {
    static constexpr bool value = false;
};
template <class Tech>
struct FoldsOnDevice<Tech, decltype(void(Tech::kFolds))> {
    static constexpr bool value = Tech::kFolds;
};

/// The closed set of techniques (gpu/hd/techniques.hpp names it once).
template <class... T>
struct TechniqueList {
    static constexpr int kSize = int(sizeof...(T));
};

/// Which samples of pixel (x, y)'s ray the brick box owns, after the technique's cheap tests:
/// a terminating technique skips a ray that stopped (opaqueU: the offset of its stop, +inf if
/// none) in front of the brick (nearT: its near distance less half a step) or of its first
/// owned sample. False when the brick casts nothing for the pixel.
template <class Tech>
VX_HD_INLINE bool brickSpan(const FrameParams& f, const RaySetup<float>& ray, int x, int y, const BrickBox<float>& box, float nearT,
                            float opaqueU, RaySpan<float>& s)
{
    if (!(ray.length > 0)) return false;
    if constexpr (Tech::kTerminates) {
        if (ray.tEnter + opaqueU < nearT) return false; // the whole brick is behind an opaque fragment
    }
    if (!ownedSpan<Tech::kSamples>(box, ray, f.gridAt(x, y), s)) return false;
    if constexpr (Tech::kTerminates) {
        if (opaqueU < s.template point<Tech::kSamples>(s.a)) return false; // starts behind a fragment that reached ert
    }
    return true;
}

/// The march over span and the fragments it makes (out: room for Tech::kMaxFragments); returns
/// how many. stopU: the offset of the sample where the ray stopped (terminating techniques),
/// else +inf.
template <class Tech, class Sampler>
VX_HD_INLINE int castSpan(const Tech& tech, const FrameParams& f, const RaySetup<float>& ray, const RaySpan<float>& s,
                          std::uint32_t key, const Sampler& sample, const MacroCells* cells, typename Tech::Fragment* out,
                          float& stopU, long& taken)
{
    auto partial = tech.template start<float>();
    tech.march(ray, s, sample, f.marchParams(), cells, partial, taken);
    stopU = INFINITY;
    if constexpr (Tech::kTerminates) {
        if (partial.stopped >= 0) stopU = s.template point<Tech::kSamples>(partial.stopped);
    }
    return tech.fragments(partial, key, s, out);
}

} // namespace vx::hd
