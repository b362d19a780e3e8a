/// @file gpu/hd/raycast.hpp
/// @brief The ray-cast core shared by the CPU backend, the CUDA kernels and the double-precision
///        reference: camera rays, volume entry/exit, the global sample grid, half-open brick
///        ownership, trilinear sampling, the transfer-function table and macrocells. The
///        marches of each technique live in its own header (gpu/hd/techniques.hpp). g++ and nvcc.
///
/// Accuracy invariants (DESIGN.md), and how this file keeps them:
/// - One sample grid per ray, fixed by the ray alone: the ray's path through the whole volume,
///   [0, L] measured in world units from its entry point, is cut into segments at
///   u = first + k * dt (k >= 0); segment 0 is [0, first], the last ends at L. Every brick
///   recomputes the same grid from the same per-ray numbers (RaySetup), bit for bit.
/// - DVR samples each segment at its midpoint and weights it by its true length:
///   a = 1 - (1 - a_tf)^(len / unit). Interior segments have len = dt exactly, the first and
///   last their partial lengths, so a homogeneous medium composites to 1 - (1 - a)^(L / unit)
///   for any step. Without jitter the first segment is dt long too (first = dt) and is
///   sampled as an interior one (fullFirstSegment), at the same point, with the table's
///   step opacity. MIP takes the segment boundaries (0, first, first + dt, ..., L) as points,
///   so a voxel at a whole number of steps from the entry face is sampled exactly.
/// - A brick owns the sample points that fall in its half-open box [lo, hi) (closed on the
///   volume's far faces), tested on the clamped sample position itself, so every sample is
///   taken by exactly one brick whatever the rounding. Owned samples of a ray form one
///   contiguous index range (a convex box crossed by a monotone sequence of points), found by
///   a conservative estimate shrunk with the exact test.
/// - Fragments carry the index of their first segment, so fragments of one pixel have a strict
///   front-to-back order even when their depths are equal (views along an axis).
#pragma once

#include <cmath>
#include <cstdint>

#include "gpu/hd/config.hpp"
#include "gpu/hd/vec.hpp"

namespace vx::hd {

/// True for a finite value: NaN and +-Inf give NaN here. Samples that touch a NaN or an
/// infinite voxel (trilinear weights of 0 included: inf * 0 is NaN) are transparent.
template <class T>
VX_HD_INLINE bool finiteValue(T v)
{
    return v - v == T(0);
}

/// Camera rays in world space. right/up/forward are orthonormal; pixel is the size of one
/// pixel at unit distance (perspective) or in world units (parallel projection).
template <class T>
struct RayGen {
    Vec3<T> eye, forward, right, up;
    T pixel;
    int width, height;
    int parallel; ///< 0: perspective from eye, 1: parallel rays starting on the eye plane

    /// Ray through the center of pixel (px, py); row 0 is the top row. d is unit length.
    VX_HD_INLINE void ray(int px, int py, Vec3<T>& o, Vec3<T>& d) const
    {
        const T sx = (T(px) + T(0.5) - T(0.5) * T(width)) * pixel;
        const T sy = (T(0.5) * T(height) - T(py) - T(0.5)) * pixel;
        if (parallel) {
            o = eye + right * sx + up * sy;
            d = forward;
        } else {
            o = eye;
            d = normalize(forward + right * sx + up * sy);
        }
    }
};

/// World -> voxel index space: voxel (i, j, k) sits at origin + (i, j, k) * spacing and the
/// volume spans [0, extent] with extent = dims - 1.
template <class T>
struct VolumeFrame {
    Vec3<T> origin, invSpacing, extent;
};

/// What every brick needs to know about one ray, computed identically for all bricks.
template <class T>
struct RaySetup {
    Vec3<T> enter;  ///< voxel-index position of the volume entry point
    Vec3<T> dir;    ///< voxel-index displacement per world unit along the ray
    Vec3<T> invDir; ///< 1 / dir per axis (unused where dir is 0)
    Vec3<T> extent;
    T tEnter;       ///< world distance from the ray origin to the entry point
    T length;       ///< world length inside the volume (0: the ray misses)

    /// Sample position u world units past the entry, clamped into the volume so that
    /// rounding never pushes a sample out of every brick.
    VX_HD_INLINE Vec3<T> at(T u) const
    {
        return {clampv(enter.x + dir.x * u, T(0), extent.x), clampv(enter.y + dir.y * u, T(0), extent.y),
                clampv(enter.z + dir.z * u, T(0), extent.z)};
    }
};

/// Narrows [t0, t1] to where the line o + t / inv (one axis of a ray, inv = 1 / direction)
/// lies in the slab [lo, hi].
template <class T>
VX_HD_INLINE void clipToSlab(T lo, T hi, T o, T inv, T& t0, T& t1)
{
    T ta = (lo - o) * inv, tb = (hi - o) * inv;
    if (ta > tb) {
        const T s = ta;
        ta = tb;
        tb = s;
    }
    t0 = maxv(t0, ta);
    t1 = minv(t1, tb);
}

/// Intersects the ray (o, d) with the volume, keeping only t >= 0 (in front of the eye).
/// @return false when the ray misses or only grazes it (length 0).
template <class T>
VX_HD_INLINE bool setupRay(const Vec3<T>& o, const Vec3<T>& d, const VolumeFrame<T>& vf, RaySetup<T>& r)
{
    const Vec3<T> ov = mul(o - vf.origin, vf.invSpacing);
    const Vec3<T> dv = mul(d, vf.invSpacing);
    T t0 = T(0), t1 = T(1e30);
    r.length = T(0);
    for (int a = 0; a < 3; ++a) {
        const T oa = ov[a], da = dv[a], ea = vf.extent[a];
        if (da == T(0)) {
            if (oa < T(0) || oa > ea) return false;
            r.invDir[a] = T(0);
            continue;
        }
        const T inv = T(1) / da;
        r.invDir[a] = inv;
        clipToSlab(T(0), ea, oa, inv, t0, t1);
    }
    if (!(t1 > t0)) return false;
    r.enter = ov + dv * t0;
    r.dir = dv;
    r.extent = vf.extent;
    r.tEnter = t0;
    r.length = t1 - t0;
    return true;
}

/// The global sample grid of a ray (see the file comment).
template <class T>
struct SegmentGrid {
    T dt;    ///< step in world units
    T first; ///< end of segment 0, in (0, dt]; dt unless jittered

    /// Whether segment 0 of a ray of n segments is a whole step: then it is marched as an
    /// interior segment (its midpoint first - dt / 2 = dt / 2 exactly), not as an end one.
    VX_HD_INLINE bool fullFirstSegment(int n) const { return n > 1 && first == dt; }

    /// Number of segments on a ray of length L (0 for L <= 0).
    VX_HD_INLINE int count(T L) const
    {
        if (!(L > T(0))) return 0;
        if (L <= first) return 1;
        return 1 + int(std::ceil((L - first) / dt));
    }
    VX_HD_INLINE T start(int i) const { return i == 0 ? T(0) : first + T(i - 1) * dt; }
    VX_HD_INLINE T end(int i, int n, T L) const { return i + 1 >= n ? L : first + T(i) * dt; }
    /// Index of the segment containing u (not clamped to the ray's count).
    VX_HD_INLINE int segmentAt(T u) const { return u < first ? 0 : 1 + int(std::floor((u - first) / dt)); }
};

/// 32-bit integer hash of a pixel (two rounds of the "lowbias32" mixer): deterministic, the
/// same on every brick, rank, thread and backend, and free of visible structure.
VX_HD_INLINE std::uint32_t pixelHash(std::uint32_t x, std::uint32_t y)
{
    std::uint32_t h = x * 0x9E3779B1u ^ (y + 0x632BE5ABu) * 0x85EBCA77u;
    for (int round = 0; round < 2; ++round) {
        h ^= h >> 16;
        h *= 0x7FEB352Du;
        h ^= h >> 15;
        h *= 0x846CA68Bu;
        h ^= h >> 16;
    }
    return h;
}

/// The sample grid of pixel (px, py) with --jitter: segment 0 ends at first = dt * f, f in
/// (0, 1] from the pixel's hash (24 bits: f is exact in float, so first never exceeds dt and
/// never reaches 0). A function of the pixel alone, so every brick cuts the ray at the same
/// points and seams stay invisible; neighbouring pixels get unrelated offsets, which turns the
/// wood-grain bands of a coarse step into noise. Without jitter the grid is {dt, dt}.
template <class T>
VX_HD_INLINE SegmentGrid<T> jitteredGrid(T dt, int px, int py)
{
    const std::uint32_t h = pixelHash(std::uint32_t(px), std::uint32_t(py));
    const T f = T((h >> 8) + 1u) * T(1.0 / 16777216.0);
    return {dt, dt * f};
}

/// The region of the volume a brick owns, in voxel index space.
template <class T>
struct BrickBox {
    Vec3<T> lo, hi;
    int closedHi; ///< bit a set: the brick touches the volume's far face on axis a

    VX_HD_INLINE bool owns(const Vec3<T>& p) const
    {
        for (int a = 0; a < 3; ++a) {
            const T v = p[a];
            if (v < lo[a]) return false;
            if ((closedHi >> a) & 1) {
                if (v > hi[a]) return false;
            } else if (!(v < hi[a])) {
                return false;
            }
        }
        return true;
    }
};

/// Owned index range [first, last] of a ray's sample points in a brick. pointU(i) gives the
/// world offset of point i, for i in [0, count). Returns false when the brick owns none.
template <class T, class PointU>
VX_HD_INLINE bool ownedRange(const BrickBox<T>& box, const RaySetup<T>& r, const SegmentGrid<T>& grid, int count,
                             PointU pointU, int& first, int& last)
{
    if (count <= 0) return false;
    // Conservative candidate interval: the ray against the box grown by a margin.
    const T eps = T(1e-3);
    T ua = T(0), ub = r.length;
    for (int a = 0; a < 3; ++a) {
        const T lo = box.lo[a] - eps, hi = box.hi[a] + eps;
        if (r.dir[a] == T(0)) {
            const T v = clampv(r.enter[a], T(0), r.extent[a]);
            if (v < lo || v > hi) return false;
            continue;
        }
        clipToSlab(lo, hi, r.enter[a], r.invDir[a], ua, ub);
    }
    if (ub < ua) return false;
    // Two indices of slack on each side absorb rounding in the estimate; the exact
    // ownership test then trims the ends.
    int a = grid.segmentAt(ua) - 2, b = grid.segmentAt(ub) + 2;
    if (a < 0) a = 0;
    if (b > count - 1) b = count - 1;
    while (a <= b && !box.owns(r.at(pointU(a)))) ++a;
    while (b >= a && !box.owns(r.at(pointU(b)))) --b;
    if (a > b) return false;
    first = a;
    last = b;
    return true;
}

/// Trilinear interpolation of a cell's corners v000 v100 v010 v110 v001 v101 v011 v111 (x
/// fastest) at fractions fx, fy, fz: x first, then y, then z. One order of operations for every
/// sampler that interpolates itself (BrickView, its gradient, the CUDA sampler's exact()), so that
/// they round alike.
template <class T>
VX_HD_INLINE T trilinear(const T v[8], T fx, T fy, T fz)
{
    const T c00 = v[0] + (v[1] - v[0]) * fx, c10 = v[2] + (v[3] - v[2]) * fx;
    const T c01 = v[4] + (v[5] - v[4]) * fx, c11 = v[6] + (v[7] - v[6]) * fx;
    const T c0 = c00 + (c10 - c00) * fy, c1 = c01 + (c11 - c01) * fy;
    return c0 + (c1 - c0) * fz;
}

/// Trilinear interpolation in a brick of float voxels (x fastest) whose voxel (0,0,0) sits at
/// index-space position lo. The brick may be a window into a larger array (strides), and an
/// axis of one voxel has stride 0, so the same arithmetic serves every shape. p must lie in
/// [lo, lo + dims - 1].
struct BrickView {
    const float* data;
    int nx, ny, nz;
    long strideY, strideZ; ///< elements between rows / slices
    Vec3f lo;

    /// Voxel edge in level-0 index units (gradient probes: hd::ShadeContext::h).
    VX_HD_INLINE float voxel() const { return 1.0f; }
    /// How far operator() may be from the exact interpolant (the CUDA texture sampler's is not
    /// 0), and that interpolant: see hd::Exact.
    static constexpr float error() { return 0.0f; }
    template <class T>
    VX_HD_INLINE T exact(const Vec3<T>& p) const
    {
        return (*this)(p);
    }

    template <class T>
    VX_HD_INLINE T operator()(const Vec3<T>& p) const
    {
        const T x = p.x - T(lo.x), y = p.y - T(lo.y), z = p.z - T(lo.z);
        // Highest base index with a neighbour: n - 2 (0 for a single-voxel axis).
        const int mx = nx > 1 ? nx - 2 : 0, my = ny > 1 ? ny - 2 : 0, mz = nz > 1 ? nz - 2 : 0;
        int ix = int(std::floor(x)), iy = int(std::floor(y)), iz = int(std::floor(z));
        ix = ix < 0 ? 0 : (ix > mx ? mx : ix);
        iy = iy < 0 ? 0 : (iy > my ? my : iy);
        iz = iz < 0 ? 0 : (iz > mz ? mz : iz);
        const T fx = x - T(ix), fy = y - T(iy), fz = z - T(iz);
        const long sx = nx > 1 ? 1 : 0, sy = ny > 1 ? strideY : 0, sz = nz > 1 ? strideZ : 0;
        const float* c = data + long(iz) * strideZ + long(iy) * strideY + ix;
        const T v[8] = {T(c[0]), T(c[sx]), T(c[sy]), T(c[sy + sx]), T(c[sz]), T(c[sz + sx]), T(c[sz + sy]), T(c[sz + sy + sx])};
        return trilinear(v, fx, fy, fz);
    }

    /// hd::gradientAt's gradient with probes one voxel either way, from the 32 voxels around
    /// p's cell: f(p + e) and f(p - e) interpolate, with p's own weights, the grid shifted by
    /// one voxel, so their difference is the interpolation of the voxels' central differences
    /// (one set of weights instead of six interpolations). false where the cell lacks a voxel
    /// on either side inside the brick (then the caller takes gradientAt; where this holds no
    /// probe of gradientAt's is clamped either).
    template <class T>
    VX_HD_INLINE bool gradient(const Vec3<T>& p, Vec3<T>& g) const
    {
        const T x = p.x - T(lo.x), y = p.y - T(lo.y), z = p.z - T(lo.z);
        const int ix = int(std::floor(x)), iy = int(std::floor(y)), iz = int(std::floor(z));
        if (ix < 1 || iy < 1 || iz < 1 || ix + 2 > nx - 1 || iy + 2 > ny - 1 || iz + 2 > nz - 1) return false;
        const T fx = x - T(ix), fy = y - T(iy), fz = z - T(iz);
        const long sy = strideY, sz = strideZ;
        const float* c = data + long(iz) * sz + long(iy) * sy + ix;
        // the voxels' central differences at the cell's corners, x fastest, then interpolated
        const long corner[8] = {0, 1, sy, sy + 1, sz, sz + 1, sz + sy, sz + sy + 1};
        T d[3][8];
        for (int k = 0; k < 8; ++k) {
            const float* v = c + corner[k];
            d[0][k] = T(v[1]) - T(v[-1]);
            d[1][k] = T(v[sy]) - T(v[-sy]);
            d[2][k] = T(v[sz]) - T(v[-sz]);
        }
        g = Vec3<T>{trilinear(d[0], fx, fy, fz) * T(0.5), trilinear(d[1], fx, fy, fz) * T(0.5), trilinear(d[2], fx, fy, fz) * T(0.5)};
        return true;
    }
};

/// A brick of a coarser level of detail sampled at level-0 index positions: level k of the
/// store is a 2^k box filter whose voxel j sits at level-0 index 2^k j + (2^k - 1) / 2, so
/// q = p * scale + offset with scale = 2^-k, offset = -(1 - 2^-k) / 2, clamped to the
/// level's extent (its last voxel stands for the volume's edge).
struct ScaledView {
    BrickView view;
    Vec3f scale, offset, extent;

    VX_HD_INLINE float voxel() const { return 1.0f / scale.x; }
    static constexpr float error() { return 0.0f; }

    template <class T>
    VX_HD_INLINE T operator()(const Vec3<T>& p) const
    {
        const Vec3<T> q{clampv(p.x * T(scale.x) + T(offset.x), T(0), T(extent.x)),
                        clampv(p.y * T(scale.y) + T(offset.y), T(0), T(extent.y)),
                        clampv(p.z * T(scale.z) + T(offset.z), T(0), T(extent.z))};
        return view(q);
    }
    template <class T>
    VX_HD_INLINE T exact(const Vec3<T>& p) const
    {
        return (*this)(p);
    }
};

/// A sampler's exact interpolant as a sampler (the gradient of an isosurface's normal).
template <class Sampler>
struct Exact {
    const Sampler& s;
    VX_HD_INLINE float voxel() const { return s.voxel(); }
    template <class T>
    VX_HD_INLINE T operator()(const Vec3<T>& p) const
    {
        return s.exact(p);
    }
};

/// Transfer function as a table over [lo, hi]: rgbaStep holds color and the opacity already
/// corrected for one full step; alphaUnit the opacity per opacity-unit length, for the partial
/// segments at the ray's ends. Entries are interpolated linearly.
struct TfTable {
    const float* rgbaStep; ///< size * 4
    const float* alphaUnit; ///< size
    int size;
    float lo, scale; ///< table position = (v - lo) * scale, clamped to [0, size - 1]

    /// Table entry i and weight w of the value (the packet loop in stages/ repeats this).
    template <class T>
    VX_HD_INLINE void locate(T v, int& i, T& w) const
    {
        T f = (v - T(lo)) * T(scale);
        f = clampv(f, T(0), T(size - 1));
        i = int(f);
        if (i > size - 2) i = size - 2;
        w = f - T(i);
    }

    template <class T>
    VX_HD_INLINE void classify(T v, T rgb[3], T& aStep, T& aUnit) const
    {
        int i;
        T w;
        locate(v, i, w);
        const float* e = rgbaStep + 4 * i;
        rgb[0] = T(e[0]) + (T(e[4]) - T(e[0])) * w;
        rgb[1] = T(e[1]) + (T(e[5]) - T(e[1])) * w;
        rgb[2] = T(e[2]) + (T(e[6]) - T(e[2])) * w;
        aStep = T(e[3]) + (T(e[7]) - T(e[3])) * w;
        aUnit = T(alphaUnit[i]) + (T(alphaUnit[i + 1]) - T(alphaUnit[i])) * w;
    }

    /// Color and full-step opacity only (interior segments).
    template <class T>
    VX_HD_INLINE void classifyStep(T v, T rgba[4]) const
    {
        int i;
        T w;
        locate(v, i, w);
        const float* e = rgbaStep + 4 * i;
        for (int c = 0; c < 4; ++c) rgba[c] = T(e[c]) + (T(e[c + 4]) - T(e[c])) * w;
    }
};

/// Empty-space skipping inside a brick: a grid of macrocells of `size` voxel cells, each
/// flagged when every value its samples can take (the min/max of the voxels they interpolate,
/// boundaries included) maps to zero opacity. Samples in a flagged cell add exactly nothing,
/// so skipping them changes no pixel. empty == nullptr: no skipping.
struct MacroCells {
    const unsigned char* empty; ///< x fastest, nx * ny * nz flags
    int nx, ny, nz;
    int size;                   ///< voxel cells per macrocell edge
    Vec3f lo;                   ///< data-space position of the grid's corner (the brick's data origin)
    Vec3f scale{1, 1, 1}, offset{0, 0, 0}; ///< level-0 index -> data space (see ScaledView)
    /// Optional, per cell: its Chebyshev distance in cells (>= 1) to the nearest cell of the
    /// other kind (empty or not) in the grid, so that a ray may go on to the faces of the cube
    /// of cells within reach - 1 before it looks again (the CPU's 16-lane loop; emptyAt and
    /// the other loops take one cell at a time). nullptr: 1 everywhere.
    const unsigned char* reach = nullptr;

    /// Flag of the cell holding p, and the ray offset u at which the ray (through p at u)
    /// leaves that cell.
    template <class T>
    VX_HD_INLINE bool emptyAt(const RaySetup<T>& r, const Vec3<T>& p, T u, T& exitU) const
    {
        int c[3];
        T exit = T(1e30);
        for (int a = 0; a < 3; ++a) {
            const T local = (p[a] * T(scale[a]) + T(offset[a]) - T(lo[a])) / T(size);
            const int n = a == 0 ? nx : (a == 1 ? ny : nz);
            int ci = int(std::floor(local));
            ci = ci < 0 ? 0 : (ci > n - 1 ? n - 1 : ci);
            c[a] = ci;
            // The cell's faces back in level-0 index space, where the ray lives.
            const T far = (T(lo[a]) + T((r.dir[a] > T(0) ? ci + 1 : ci) * size) - T(offset[a])) / T(scale[a]);
            if (r.dir[a] != T(0)) exit = minv(exit, u + (far - p[a]) * r.invDir[a]);
        }
        exitU = exit;
        return empty[(c[2] * ny + c[1]) * nx + c[0]] != 0;
    }
};


/// Which points of a ray's sample grid a technique samples (hd::Technique::kSamples).
enum class SampleAt {
    Midpoints,  ///< segment i at its midpoint, weighted by its length: n samples for n segments
    Boundaries, ///< the segment boundaries 0, first, first + dt, ..., L: n + 1 points (a voxel at a
                ///< whole number of steps from the entry face is sampled exactly)
};

/// The samples of one ray that one brick owns: points [a, b] of the ray's grid.
template <class T>
struct RaySpan {
    SegmentGrid<T> grid;
    T length; ///< the ray's length inside the volume
    int n;    ///< segments of the ray
    int a, b; ///< owned sample indices, inclusive

    VX_HD_INLINE T midpoint(int i) const { return T(0.5) * (grid.start(i) + grid.end(i, n, length)); }
    VX_HD_INLINE T boundary(int i) const { return i >= n ? length : grid.start(i); }
    /// World offset of sample i past the ray's entry.
    template <SampleAt kAt>
    VX_HD_INLINE T point(int i) const
    {
        return kAt == SampleAt::Midpoints ? midpoint(i) : boundary(i);
    }
    /// Samples on the whole ray.
    template <SampleAt kAt>
    VX_HD_INLINE int points() const
    {
        return kAt == SampleAt::Midpoints ? n : n + 1;
    }
};

/// The samples of `ray` (cut by `grid`) that `box` owns, as RaySpan. False when it owns none.
/// The one per-pixel set-up of a ray against a brick for every backend (the CPU's 16-lane
/// set-up, stages setupRow16, repeats it for sixteen rays with the same bits).
template <SampleAt kAt, class T>
VX_HD_INLINE bool ownedSpan(const BrickBox<T>& box, const RaySetup<T>& ray, const SegmentGrid<T>& grid, RaySpan<T>& s)
{
    s.grid = grid;
    s.length = ray.length;
    s.n = grid.count(ray.length);
    return ownedRange(box, ray, grid, s.template points<kAt>(), [&](int i) { return s.template point<kAt>(i); }, s.a, s.b);
}

/// Every sample of the ray (one brick holding the whole volume: the reference).
template <SampleAt kAt, class T>
VX_HD_INLINE RaySpan<T> wholeSpan(const RaySetup<T>& ray, const SegmentGrid<T>& grid)
{
    RaySpan<T> s{grid, ray.length, grid.count(ray.length), 0, 0};
    s.b = s.template points<kAt>() - 1;
    return s;
}

} // namespace vx::hd
