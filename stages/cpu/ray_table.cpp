#include "stages/cpu/ray_table.hpp"

#if defined(__AVX2__)
#  include <immintrin.h>
#endif

namespace vx::stages {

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
