/// @file gpu/hd/shaded_dvr.hpp
/// @brief Emission-absorption with gradient shading (--mode dvr --shade): hd::Dvr whose samples
///        with opacity are lit (gpu/hd/lighting.hpp) before they are composited. g++ and nvcc.
///
/// A technique of its own rather than a flag of hd::Dvr, so that the unshaded kernels and CPU
/// loops carry none of its code; its fragments, compositing and stitch are Dvr's. Gradients are
/// taken only at samples the transfer function gives opacity, so transparent space costs what
/// it costs unshaded; its default step is half DVR's (kDefaultStep). Bricks carry two voxels of apron, so that every gradient probe reads the
/// brick's own data and the image does not depend on how the volume is cut.
#pragma once

#include "gpu/hd/config.hpp"
#include "gpu/hd/dvr.hpp"
#include "gpu/hd/lighting.hpp"

namespace vx::hd {

struct ShadedDvr : Dvr {
    static constexpr const char* kName = "dvr-shaded";
    static constexpr const char* kSummary = "emission-absorption volume rendering, lit (--mode dvr --shade)";
    static constexpr const char* kOption = "--shade"; ///< with --mode dvr
    static constexpr bool kPreintegrates = false;
    /// Lit colors vary faster along a ray than unlit ones (the normal turns through features,
    /// fastest where the gradient is small): half the unlit default step keeps the default
    /// image within 1/255 (p99) of the reference (tests/stages/test_lighting.cpp).
    static constexpr double kDefaultStep = 0.25;

    Lighting lighting;

    template <class T, class Sampler, class Classifier>
    VX_HD_INLINE void march(const RaySetup<T>& ray, const RaySpan<T>& s, const Sampler& sample, const MarchParams<T, Classifier>& m,
                            const MacroCells* cells, Partial<T>& p, long& taken) const
    {
        const ShadeContext<T> shade{lighting, m.light, viewDirection(ray.dir, m.invSpacing), m.invSpacing, ray.extent, T(sample.voxel())};
        p.stopped = marchDvr(ray, s.grid, s.n, s.a, s.b, sample, m.tf, m.invUnit, m.stopT, p.acc, taken, cells, shade);
    }
    /// Gradient probes one voxel either side of a sample, which trilinear interpolation reads one
    /// further.
    int apronVoxels(double) const { return 2; }
};

} // namespace vx::hd
