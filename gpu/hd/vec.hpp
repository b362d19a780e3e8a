/// @file gpu/hd/vec.hpp
/// @brief Small fixed-size vectors for ray math. g++ and nvcc.
#pragma once

#include <cmath>

#include "gpu/hd/config.hpp"

namespace vx::hd {

template <class T>
struct Vec3 {
    T x, y, z;

    VX_HD_INLINE T operator[](int i) const { return i == 0 ? x : (i == 1 ? y : z); }
    VX_HD_INLINE T& operator[](int i) { return i == 0 ? x : (i == 1 ? y : z); }
    template <class U>
    VX_HD_INLINE static Vec3 from(const Vec3<U>& v) { return {T(v.x), T(v.y), T(v.z)}; }
};

template <class T> VX_HD_INLINE Vec3<T> operator+(Vec3<T> a, Vec3<T> b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
template <class T> VX_HD_INLINE Vec3<T> operator-(Vec3<T> a, Vec3<T> b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
template <class T> VX_HD_INLINE Vec3<T> operator*(Vec3<T> a, T s) { return {a.x * s, a.y * s, a.z * s}; }
template <class T> VX_HD_INLINE Vec3<T> operator*(T s, Vec3<T> a) { return {a.x * s, a.y * s, a.z * s}; }
template <class T> VX_HD_INLINE Vec3<T> mul(Vec3<T> a, Vec3<T> b) { return {a.x * b.x, a.y * b.y, a.z * b.z}; }
template <class T> VX_HD_INLINE T dot(Vec3<T> a, Vec3<T> b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
template <class T> VX_HD_INLINE Vec3<T> cross(Vec3<T> a, Vec3<T> b)
{
    return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
template <class T> VX_HD_INLINE T length(Vec3<T> a) { return std::sqrt(dot(a, a)); }
template <class T> VX_HD_INLINE Vec3<T> normalize(Vec3<T> a) { return a * (T(1) / length(a)); }

template <class T> VX_HD_INLINE T clampv(T v, T lo, T hi) { return v < lo ? lo : (v > hi ? hi : v); }
template <class T> VX_HD_INLINE T minv(T a, T b) { return b < a ? b : a; }
template <class T> VX_HD_INLINE T maxv(T a, T b) { return a < b ? b : a; }

using Vec3f = Vec3<float>;
using Vec3d = Vec3<double>;

} // namespace vx::hd
