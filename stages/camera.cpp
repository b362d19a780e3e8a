#include "stages/camera.hpp"

#include <cmath>
#include <numbers>

#if defined(__AVX2__)
#  include <immintrin.h>
#endif

#include "pipeline/error.hpp"

namespace vx::stages {
namespace {

using hd::Vec3d;

/// Rodrigues rotation of v about the unit axis k by angle (radians).
Vec3d rotate(const Vec3d& v, const Vec3d& k, double angle)
{
    const double c = std::cos(angle), s = std::sin(angle);
    return v * c + hd::cross(k, v) * s + k * (hd::dot(k, v) * (1 - c));
}

double radians(double degrees) { return degrees * std::numbers::pi / 180.0; }

} // namespace

Camera::Camera(const Bounds& b, const CameraOptions& o) : m_width(o.width), m_height(o.height), m_parallel(o.parallel)
{
    if (o.width < 1 || o.height < 1) throw InputError("image size must be at least 1x1");
    if (!(o.zoom > 0) || !std::isfinite(o.zoom)) throw InputError("--zoom must be a positive number");
    if (!std::isfinite(o.azimuth) || !std::isfinite(o.elevation)) throw InputError("camera angles must be finite");
    if (!(o.dolly > 0) || !std::isfinite(o.dolly)) throw InputError("--dolly must be a positive number");
    m_focal = (b.lo + b.hi) * 0.5;
    double radius = 0.5 * hd::length(b.hi - b.lo);
    if (radius == 0) radius = 0.5; // vtkRenderer::ResetCamera does the same for empty bounds
    const double angle = radians(o.viewAngle);
    const double distance = radius / std::sin(angle * 0.5) / o.dolly;

    Vec3d offset{0, 0, distance}; // position - focal point
    Vec3d up{0, 1, 0};
    offset = rotate(offset, up, radians(o.azimuth));
    const Vec3d forward0 = hd::normalize(offset * -1.0);
    const Vec3d right0 = hd::normalize(hd::cross(forward0, up));
    // vtkCamera::Elevation rotates about -right; carrying view-up along matches
    // Elevation followed by OrthogonalizeViewUp, and stays defined at +-90 degrees.
    const Vec3d axis = right0 * -1.0;
    offset = rotate(offset, axis, radians(o.elevation));
    up = rotate(up, axis, radians(o.elevation));

    m_position = m_focal + offset;
    m_forward = hd::normalize(offset * -1.0);
    m_right = hd::normalize(hd::cross(m_forward, up));
    m_up = hd::cross(m_right, m_forward);
    if (m_parallel) {
        const double parallelScale = radius / o.zoom; // half the viewport height, world units
        m_pixel = 2.0 * parallelScale / double(m_height);
    } else {
        const double halfAngle = 0.5 * angle / o.zoom;
        m_pixel = 2.0 * std::tan(halfAngle) / double(m_height);
    }
}

bool Camera::project(const hd::Vec3d& world, double& px, double& py) const
{
    const Vec3d v = world - m_position;
    double sx = hd::dot(v, m_right), sy = hd::dot(v, m_up);
    if (!m_parallel) {
        const double z = hd::dot(v, m_forward);
        if (z <= 1e-9 * (1.0 + hd::length(v))) return false;
        sx /= z;
        sy /= z;
    }
    px = sx / m_pixel + 0.5 * m_width;
    py = 0.5 * m_height - sy / m_pixel;
    return true;
}

void setupRayRow(const hd::RayGen<float>& gen, const hd::VolumeFrame<float>& vf, int y, int x0, int x1, hd::RaySetup<float>* rays)
{
    int x = x0;
#if defined(__AVX2__)
    // Lane by lane the scalar expressions of RayGen::ray and setupRay (no contraction: the
    // build has -ffp-contract=off and these are separate multiplies and adds).
    const auto bc = [](float v) { return _mm256_set1_ps(v); };
    const __m256 half = bc(0.5f), zero = _mm256_setzero_ps(), one = bc(1.0f);
    const float sy = (0.5f * float(gen.height) - float(y) - 0.5f) * gen.pixel;
    const __m256 vsy = bc(sy);
    const float halfW = 0.5f * float(gen.width);
    for (; x + 8 <= x1; x += 8) {
        const __m256 px = _mm256_cvtepi32_ps(_mm256_add_epi32(_mm256_set1_epi32(x), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7)));
        const __m256 sx = _mm256_mul_ps(_mm256_sub_ps(_mm256_add_ps(px, half), bc(halfW)), bc(gen.pixel));
        __m256 o[3], d[3];
        for (int a = 0; a < 3; ++a) {
            const __m256 fwd = bc(gen.forward[a]), rt = bc(gen.right[a]), up = bc(gen.up[a]);
            if (gen.parallel) {
                o[a] = _mm256_add_ps(_mm256_add_ps(bc(gen.eye[a]), _mm256_mul_ps(rt, sx)), _mm256_mul_ps(up, vsy));
                d[a] = fwd;
            } else {
                o[a] = bc(gen.eye[a]);
                d[a] = _mm256_add_ps(_mm256_add_ps(fwd, _mm256_mul_ps(rt, sx)), _mm256_mul_ps(up, vsy));
            }
        }
        if (!gen.parallel) { // normalize: v * (1 / sqrt(dot(v, v)))
            const __m256 dd = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(d[0], d[0]), _mm256_mul_ps(d[1], d[1])), _mm256_mul_ps(d[2], d[2]));
            const __m256 inv = _mm256_div_ps(one, _mm256_sqrt_ps(dd));
            for (int a = 0; a < 3; ++a) d[a] = _mm256_mul_ps(d[a], inv);
        }
        __m256 ov[3], dv[3], invDir[3];
        __m256 t0 = zero, t1 = bc(1e30f), miss = zero; // miss: all ones where a flat axis is outside
        for (int a = 0; a < 3; ++a) {
            const __m256 is = bc(vf.invSpacing[a]), ea = bc(vf.extent[a]);
            ov[a] = _mm256_mul_ps(_mm256_sub_ps(o[a], bc(vf.origin[a])), is);
            dv[a] = _mm256_mul_ps(d[a], is);
            const __m256 flat = _mm256_cmp_ps(dv[a], zero, _CMP_EQ_OQ);
            const __m256 outside = _mm256_or_ps(_mm256_cmp_ps(ov[a], zero, _CMP_LT_OQ), _mm256_cmp_ps(ov[a], ea, _CMP_GT_OQ));
            miss = _mm256_or_ps(miss, _mm256_and_ps(flat, outside));
            const __m256 inv = _mm256_div_ps(one, dv[a]); // (inf on flat lanes: not used)
            invDir[a] = _mm256_andnot_ps(flat, inv);
            const __m256 ta = _mm256_mul_ps(_mm256_sub_ps(zero, ov[a]), inv), tb = _mm256_mul_ps(_mm256_sub_ps(ea, ov[a]), inv);
            const __m256 swap = _mm256_cmp_ps(ta, tb, _CMP_GT_OQ);
            const __m256 lo = _mm256_blendv_ps(ta, tb, swap), hi = _mm256_blendv_ps(tb, ta, swap);
            const __m256 nt0 = _mm256_blendv_ps(t0, lo, _mm256_cmp_ps(t0, lo, _CMP_LT_OQ)); // maxv(t0, lo)
            const __m256 nt1 = _mm256_blendv_ps(t1, hi, _mm256_cmp_ps(hi, t1, _CMP_LT_OQ)); // minv(t1, hi)
            t0 = _mm256_blendv_ps(nt0, t0, flat);
            t1 = _mm256_blendv_ps(nt1, t1, flat);
        }
        const __m256 hit = _mm256_andnot_ps(miss, _mm256_cmp_ps(t1, t0, _CMP_GT_OQ));
        alignas(32) float f[11][8];
        for (int a = 0; a < 3; ++a) {
            _mm256_store_ps(f[a], _mm256_add_ps(ov[a], _mm256_mul_ps(dv[a], t0)));
            _mm256_store_ps(f[3 + a], dv[a]);
            _mm256_store_ps(f[6 + a], invDir[a]);
        }
        _mm256_store_ps(f[9], t0);
        _mm256_store_ps(f[10], _mm256_and_ps(hit, _mm256_sub_ps(t1, t0)));
        for (int l = 0; l < 8; ++l) {
            hd::RaySetup<float>& r = rays[x + l];
            r.enter = {f[0][l], f[1][l], f[2][l]};
            r.dir = {f[3][l], f[4][l], f[5][l]};
            r.invDir = {f[6][l], f[7][l], f[8][l]};
            r.extent = vf.extent;
            r.tEnter = f[9][l];
            r.length = f[10][l];
        }
    }
#endif
    for (; x < x1; ++x) {
        hd::Vec3f o, d;
        gen.ray(x, y, o, d);
        hd::setupRay(o, d, vf, rays[x]);
    }
}

} // namespace vx::stages
