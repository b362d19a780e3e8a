/// @file gpu/hd/lighting.hpp
/// @brief Gradient shading as VTK and ParaView shade volumes: central differences of the
///        interpolated field and Blinn-Phong under a headlight. g++ and nvcc.
///
/// Model (vtkVolumeProperty's, with ParaView's default light and two-sided lighting):
///   color = c (ambient + diffuse |n.l|) + specular |n.h|^power,   h = normalize(l + v)
/// with c the transfer function's color, n the unit gradient in world space, l the direction
/// toward the light (a headlight: from the focal point toward the camera, the same for every
/// sample) and v toward the eye along the ray. Two-sided: the gradient's sign says which way
/// values grow, not which side faces the light, so n and -n light alike. A zero gradient
/// (a homogeneous region) or one touching a NaN voxel has no direction: ambient only, as VTK.
#pragma once

#include <cmath>

#include "gpu/hd/config.hpp"
#include "gpu/hd/raycast.hpp"
#include "gpu/hd/vec.hpp"

namespace vx::hd {

/// vtkVolumeProperty's coefficients and defaults.
struct Lighting {
    float ambient = 0.1f;
    float diffuse = 0.7f;
    float specular = 0.2f;
    float power = 10.0f; ///< specular power

    /// rgb (the transfer function's color) lit at a sample whose world gradient is g, for
    /// light direction l and view direction v (unit, world).
    template <class T>
    VX_HD_INLINE void shade(T rgb[3], const Vec3<T>& g, const Vec3<T>& l, const Vec3<T>& v) const
    {
        const T len = length(g);
        T lit = T(ambient), spec = T(0);
        if (len > T(0) && finiteValue(len)) {
            const Vec3<T> n = g * (T(1) / len);
            lit += T(diffuse) * std::fabs(dot(n, l));
            const Vec3<T> hv = l + v;
            const T hl = length(hv);
            if (hl > T(0)) spec = T(specular) * std::pow(std::fabs(dot(n, hv * (T(1) / hl))), T(power));
        }
        for (int c = 0; c < 3; ++c) rgb[c] = rgb[c] * lit + spec;
    }
};

/// The field's gradient at p (level-0 index space) by central differences h index units either
/// way, each probe clamped into the volume [0, extent]: one-sided at the volume's faces, so
/// every brick (its apron holding the probes) gets the whole volume's gradient. Per index unit.
template <class T, class Sampler>
VX_HD_INLINE Vec3<T> gradientAt(const Sampler& sample, const Vec3<T>& p, const Vec3<T>& extent, T h)
{
    Vec3<T> g{T(0), T(0), T(0)};
    for (int a = 0; a < 3; ++a) {
        Vec3<T> lo = p, hi = p;
        lo[a] = clampv(p[a] - h, T(0), extent[a]);
        hi[a] = clampv(p[a] + h, T(0), extent[a]);
        const T d = hi[a] - lo[a];
        if (d > T(0)) g[a] = (sample(hi) - sample(lo)) / d;
    }
    return g;
}

/// What shading needs besides a sample's position: the coefficients, the light and the view
/// directions (world) and the index-to-world scale of gradients.
template <class T>
struct ShadeContext {
    static constexpr bool kOn = true;
    Lighting lighting;
    Vec3<T> light;      ///< toward the light, unit, world
    Vec3<T> view;       ///< toward the eye along this ray, unit, world
    Vec3<T> invSpacing; ///< world gradient = index gradient * invSpacing
    Vec3<T> extent;     ///< the volume in level-0 index space
    T h;                ///< probe distance: one voxel of the level sampled (level-0 index units)

    /// rgb lit at p, sampled through `sample`.
    template <class Sampler>
    VX_HD_INLINE void operator()(T rgb[3], const Sampler& sample, const Vec3<T>& p) const
    {
        const Vec3<T> g = gradientAt(sample, p, extent, h);
        lighting.shade(rgb, mul(g, invSpacing), light, view);
    }
};

/// The unit direction toward the eye of a ray whose index-space direction is dir (world unit
/// direction times invSpacing).
template <class T>
VX_HD_INLINE Vec3<T> viewDirection(const Vec3<T>& dir, const Vec3<T>& invSpacing)
{
    return normalize(Vec3<T>{-dir.x / invSpacing.x, -dir.y / invSpacing.y, -dir.z / invSpacing.z});
}

} // namespace vx::hd
