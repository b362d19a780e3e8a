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
#include <type_traits>
#include <utility>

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
    /// light direction l and half vector half (halfVector(l, v); unit, world).
    template <class T>
    VX_HD_INLINE void shade(T rgb[3], const Vec3<T>& g, const Vec3<T>& l, const Vec3<T>& half) const
    {
        const T len = length(g);
        T lit = T(ambient), spec = T(0);
        if (len > T(0) && finiteValue(len)) {
            const Vec3<T> n = g * (T(1) / len);
            lit += T(diffuse) * std::fabs(dot(n, l));
            spec = T(specular) * raised(std::fabs(dot(n, half)));
        }
        for (int c = 0; c < 3; ++c) rgb[c] = rgb[c] * lit + spec;
    }

    /// x^power, x in [0, 1]. Whole powers up to 128 (VTK's default 10 among them) by repeated
    /// squaring: pow is the most expensive step of a lit sample, and squaring is as accurate.
    template <class T>
    VX_HD_INLINE T raised(T x) const
    {
        const int k = int(power);
        if (T(k) != T(power) || k < 0 || k > 128) return std::pow(x, T(power));
        T r = T(1);
        for (int e = k; e > 0; e >>= 1) {
            if (e & 1) r *= x;
            x *= x;
        }
        return r;
    }

    /// The Blinn-Phong half vector of light direction l and view direction v (unit), or zero
    /// where they are opposite (no highlight can be seen).
    template <class T>
    VX_HD_INLINE static Vec3<T> halfVector(const Vec3<T>& l, const Vec3<T>& v)
    {
        const Vec3<T> hv = l + v;
        const T hl = length(hv);
        return hl > T(0) ? hv * (T(1) / hl) : Vec3<T>{T(0), T(0), T(0)};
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

/// Whether a Sampler takes gradients itself: bool gradient(const Vec3<T>& p, Vec3<T>& g).
template <class Sampler, class T, class = void>
struct TakesGradient : std::false_type {};
template <class Sampler, class T>
struct TakesGradient<Sampler, T, std::void_t<decltype(std::declval<const Sampler&>().gradient(std::declval<const Vec3<T>&>(), std::declval<Vec3<T>&>()))>>
    : std::true_type {};

/// What shading needs besides a sample's position: the coefficients, the light direction and
/// this ray's half vector (world), and the index-to-world scale of gradients.
template <class T>
struct ShadeContext {
    static constexpr bool kOn = true;
    Lighting lighting;
    Vec3<T> light;      ///< toward the light, unit, world
    Vec3<T> half;       ///< Lighting::halfVector of the light and this ray's view direction (the same all along it)
    Vec3<T> invSpacing; ///< world gradient = index gradient * invSpacing
    Vec3<T> extent;     ///< the volume in level-0 index space
    T h;                ///< probe distance: one voxel of the level sampled (level-0 index units)

    /// view: toward the eye along the ray, unit, world.
    VX_HD_INLINE ShadeContext(const Lighting& l, const Vec3<T>& lightDir, const Vec3<T>& view, const Vec3<T>& invSpacing_,
                              const Vec3<T>& extent_, T h_)
        : lighting(l), light(lightDir), half(Lighting::halfVector(lightDir, view)), invSpacing(invSpacing_), extent(extent_), h(h_)
    {
    }

    /// rgb lit at p, sampled through `sample`. A sampler may take gradientAt's gradient itself
    /// (hd::BrickView::gradient, from one cell's neighbourhood) where it can.
    template <class Sampler>
    VX_HD_INLINE void operator()(T rgb[3], const Sampler& sample, const Vec3<T>& p) const
    {
        Vec3<T> g;
        if constexpr (TakesGradient<Sampler, T>::value) {
            if (!sample.gradient(p, g)) g = gradientAt(sample, p, extent, h);
        } else {
            g = gradientAt(sample, p, extent, h);
        }
        lighting.shade(rgb, mul(g, invSpacing), light, half);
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
