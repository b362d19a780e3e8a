/// @file stages/dvr_packet.hpp
/// @brief The CPU backend's DVR inner loop for eight rays at once (AVX2 gathers), doing the
///        same arithmetic as hd::marchDvr's interior loop, lane by lane, in the same order:
///        a pixel gets the same bits from either. Host compilers only (g++ with AVX2).
///
/// Each lane keeps its own segment index, so lanes skip empty macrocells, stop early and
/// finish independently; a lane that is done just idles until the packet is done. The end
/// segments of a ray (partial lengths, pow) stay scalar, in hd::marchDvr's code.
#pragma once

#if defined(__AVX2__)
#  define VX_HAVE_DVR_PACKET 1
#  include <immintrin.h>
#endif

#include <cmath>
#include <cstdint>

#include "gpu/hd/raycast.hpp"

namespace vx::stages {

/// One ray of a packet: where its interior segments start and end, and its accumulators.
struct PacketLane {
    const hd::RaySetup<float>* ray = nullptr; ///< nullptr: the lane is idle
    int next = 0;          ///< first interior segment to take
    int last = -1;         ///< last interior segment it may take (inclusive)
    int stopped = -1;      ///< segment where it reached ert, or -1
    float acc[4] = {0, 0, 0, 1}; ///< premultiplied rgb, transmittance
};

#if defined(VX_HAVE_DVR_PACKET)

/// Marches the interior segments of up to eight lanes; cells.empty == nullptr: no skipping.
/// Returns the number of samples evaluated; each lane's next/stopped/acc are updated.
/// The brick's voxel offsets must fit in int32 (see packetFits).
inline long marchPacket(PacketLane* lanes, int count, const hd::SegmentGrid<float>& g, const hd::BrickView& view,
                        const hd::TfTable& tf, float stopT, const hd::MacroCells& cells)
{
    alignas(32) float ex[8], ey[8], ez[8], dx[8], dy[8], dz[8], ix_[8], iy_[8], iz_[8];
    alignas(32) std::int32_t idx[8], last[8];
    alignas(32) float cr[8], cg[8], cb[8], tr[8];
    for (int l = 0; l < 8; ++l) {
        const bool on = l < count && lanes[l].ray != nullptr && lanes[l].stopped < 0 && lanes[l].next <= lanes[l].last;
        const hd::RaySetup<float>* r = on ? lanes[l].ray : nullptr;
        ex[l] = r ? r->enter.x : 0, ey[l] = r ? r->enter.y : 0, ez[l] = r ? r->enter.z : 0;
        dx[l] = r ? r->dir.x : 0, dy[l] = r ? r->dir.y : 0, dz[l] = r ? r->dir.z : 0;
        ix_[l] = r ? r->invDir.x : 0, iy_[l] = r ? r->invDir.y : 0, iz_[l] = r ? r->invDir.z : 0;
        idx[l] = on ? lanes[l].next : 1;
        last[l] = on ? lanes[l].last : 0; // idle lanes: next > last
        cr[l] = on ? lanes[l].acc[0] : 0, cg[l] = on ? lanes[l].acc[1] : 0, cb[l] = on ? lanes[l].acc[2] : 0;
        tr[l] = on ? lanes[l].acc[3] : 1;
    }
    const __m256 vex = _mm256_load_ps(ex), vey = _mm256_load_ps(ey), vez = _mm256_load_ps(ez);
    const __m256 vdx = _mm256_load_ps(dx), vdy = _mm256_load_ps(dy), vdz = _mm256_load_ps(dz);
    __m256i vi = _mm256_load_si256(reinterpret_cast<const __m256i*>(idx));
    const __m256i vlast = _mm256_load_si256(reinterpret_cast<const __m256i*>(last));
    __m256 vcr = _mm256_load_ps(cr), vcg = _mm256_load_ps(cg), vcb = _mm256_load_ps(cb), vtr = _mm256_load_ps(tr);
    __m256i vstop = _mm256_set1_epi32(-1);
    __m256i done = _mm256_cmpgt_epi32(vi, vlast); // all ones: lane finished or idle
    __m256 checkAt = _mm256_set1_ps(-1.0f);

    const __m256 first = _mm256_set1_ps(g.first), dt = _mm256_set1_ps(g.dt), half = _mm256_set1_ps(0.5f);
    const __m256 lox = _mm256_set1_ps(view.lo.x), loy = _mm256_set1_ps(view.lo.y), loz = _mm256_set1_ps(view.lo.z);
    const __m256i zero = _mm256_setzero_si256(), one = _mm256_set1_epi32(1);
    const __m256i mx = _mm256_set1_epi32(view.nx > 1 ? view.nx - 2 : 0), my = _mm256_set1_epi32(view.ny > 1 ? view.ny - 2 : 0),
                  mz = _mm256_set1_epi32(view.nz > 1 ? view.nz - 2 : 0);
    const int sx = view.nx > 1 ? 1 : 0, sy = view.ny > 1 ? int(view.strideY) : 0, sz = view.nz > 1 ? int(view.strideZ) : 0;
    const __m256i vsy = _mm256_set1_epi32(int(view.strideY)), vsz = _mm256_set1_epi32(int(view.strideZ));
    const __m256 tlo = _mm256_set1_ps(tf.lo), tscale = _mm256_set1_ps(tf.scale);
    const __m256 tmax = _mm256_set1_ps(float(tf.size - 1));
    const __m256i tcap = _mm256_set1_epi32(tf.size - 2);
    const __m256 vstopT = _mm256_set1_ps(stopT);
    const float* data = view.data;
    const float* table = tf.rgbaStep;
    long taken = 0;

    for (;;) {
        if (_mm256_movemask_epi8(done) == -1) break;
        const __m256 active = _mm256_castsi256_ps(_mm256_xor_si256(done, _mm256_set1_epi32(-1)));
        const __m256 u = _mm256_add_ps(first, _mm256_mul_ps(_mm256_sub_ps(_mm256_cvtepi32_ps(vi), half), dt));
        const __m256 px = _mm256_add_ps(vex, _mm256_mul_ps(vdx, u));
        const __m256 py = _mm256_add_ps(vey, _mm256_mul_ps(vdy, u));
        const __m256 pz = _mm256_add_ps(vez, _mm256_mul_ps(vdz, u));
        __m256 sampling = active;
        if (cells.empty != nullptr) {
            // Lanes past their checkAt look their macrocell up, as hd::marchDvr does.
            const __m256 look = _mm256_and_ps(active, _mm256_cmp_ps(u, checkAt, _CMP_GE_OQ));
            const int lookMask = _mm256_movemask_ps(look);
            if (lookMask) {
                alignas(32) float pu[8], ppx[8], ppy[8], ppz[8];
                _mm256_store_ps(pu, u);
                _mm256_store_ps(ppx, px);
                _mm256_store_ps(ppy, py);
                _mm256_store_ps(ppz, pz);
                alignas(32) float exitU[8], isEmpty[8];
                _mm256_store_ps(exitU, checkAt);
                for (int l = 0; l < 8; ++l) {
                    isEmpty[l] = 0;
                    if (!((lookMask >> l) & 1)) continue;
                    hd::RaySetup<float> r;
                    r.dir = {dx[l], dy[l], dz[l]};
                    r.invDir = {ix_[l], iy_[l], iz_[l]};
                    float e;
                    const bool empty = cells.emptyAt(r, hd::Vec3f{ppx[l], ppy[l], ppz[l]}, pu[l], e);
                    exitU[l] = e;
                    isEmpty[l] = empty ? 1.0f : 0.0f;
                }
                const __m256 vexit = _mm256_load_ps(exitU);
                const __m256 emptyLanes = _mm256_and_ps(look, _mm256_cmp_ps(_mm256_load_ps(isEmpty), _mm256_setzero_ps(), _CMP_NEQ_OQ));
                // Non-empty lanes that looked: the next look-up is at the cell's exit.
                checkAt = _mm256_blendv_ps(checkAt, vexit, _mm256_andnot_ps(emptyLanes, look));
                if (_mm256_movemask_ps(emptyLanes)) {
                    alignas(32) std::int32_t iv[8];
                    _mm256_store_si256(reinterpret_cast<__m256i*>(iv), vi);
                    const int em = _mm256_movemask_ps(emptyLanes);
                    for (int l = 0; l < 8; ++l) {
                        if (!((em >> l) & 1)) continue;
                        const float next = std::ceil((exitU[l] - 1e-4f * g.dt - g.first) / g.dt + 0.5f);
                        const int j = next > 2e9f ? last[l] + 1 : int(next);
                        iv[l] = j > iv[l] + 1 ? j : iv[l] + 1;
                    }
                    vi = _mm256_load_si256(reinterpret_cast<const __m256i*>(iv));
                    sampling = _mm256_andnot_ps(emptyLanes, active);
                }
            }
        }
        const int sampleMask = _mm256_movemask_ps(sampling);
        if (sampleMask) {
            taken += __builtin_popcount(unsigned(sampleMask));
            const __m256 x = _mm256_sub_ps(px, lox), y = _mm256_sub_ps(py, loy), z = _mm256_sub_ps(pz, loz);
            __m256i xi = _mm256_cvttps_epi32(_mm256_floor_ps(x)), yi = _mm256_cvttps_epi32(_mm256_floor_ps(y)),
                    zi = _mm256_cvttps_epi32(_mm256_floor_ps(z));
            xi = _mm256_max_epi32(zero, _mm256_min_epi32(xi, mx));
            yi = _mm256_max_epi32(zero, _mm256_min_epi32(yi, my));
            zi = _mm256_max_epi32(zero, _mm256_min_epi32(zi, mz));
            const __m256 fx = _mm256_sub_ps(x, _mm256_cvtepi32_ps(xi)), fy = _mm256_sub_ps(y, _mm256_cvtepi32_ps(yi)),
                         fz = _mm256_sub_ps(z, _mm256_cvtepi32_ps(zi));
            __m256i base = _mm256_add_epi32(_mm256_add_epi32(_mm256_mullo_epi32(zi, vsz), _mm256_mullo_epi32(yi, vsy)), xi);
            // Idle lanes read voxel 0 of the brick (always valid) and are masked out below.
            base = _mm256_and_si256(base, _mm256_castps_si256(sampling));
            const auto at = [&](int offset) { return _mm256_i32gather_ps(data + offset, base, 4); };
            const __m256 v000 = at(0), v100 = at(sx), v010 = at(sy), v110 = at(sy + sx);
            const __m256 v001 = at(sz), v101 = at(sz + sx), v011 = at(sz + sy), v111 = at(sz + sy + sx);
            const auto lerp = [](__m256 a, __m256 b, __m256 w) { return _mm256_add_ps(a, _mm256_mul_ps(_mm256_sub_ps(b, a), w)); };
            const __m256 c00 = lerp(v000, v100, fx), c10 = lerp(v010, v110, fx);
            const __m256 c01 = lerp(v001, v101, fx), c11 = lerp(v011, v111, fx);
            const __m256 c0 = lerp(c00, c10, fy), c1 = lerp(c01, c11, fy);
            const __m256 v = lerp(c0, c1, fz);
            // NaN, +-Inf: transparent (v - v is 0 only for a finite v, as hd::finiteValue)
            const __m256 use = _mm256_and_ps(sampling, _mm256_cmp_ps(_mm256_sub_ps(v, v), _mm256_setzero_ps(), _CMP_EQ_OQ));
            __m256 f = _mm256_mul_ps(_mm256_sub_ps(v, tlo), tscale);
            f = _mm256_min_ps(_mm256_max_ps(f, _mm256_setzero_ps()), tmax);
            f = _mm256_and_ps(f, use);
            __m256i ti = _mm256_min_epi32(_mm256_cvttps_epi32(f), tcap);
            const __m256 w = _mm256_sub_ps(f, _mm256_cvtepi32_ps(ti));
            const __m256i e = _mm256_slli_epi32(ti, 2);
            const auto entry = [&](int c) { return lerp(_mm256_i32gather_ps(table + c, e, 4), _mm256_i32gather_ps(table + c + 4, e, 4), w); };
            const __m256 r = entry(0), gg = entry(1), b = entry(2), a = entry(3);
            const __m256 wt = _mm256_and_ps(_mm256_mul_ps(vtr, a), use);
            vcr = _mm256_add_ps(vcr, _mm256_mul_ps(wt, r));
            vcg = _mm256_add_ps(vcg, _mm256_mul_ps(wt, gg));
            vcb = _mm256_add_ps(vcb, _mm256_mul_ps(wt, b));
            vtr = _mm256_blendv_ps(vtr, _mm256_sub_ps(vtr, wt), use);
            const __m256i stopNow = _mm256_castps_si256(_mm256_and_ps(use, _mm256_cmp_ps(vtr, vstopT, _CMP_LE_OQ)));
            vstop = _mm256_blendv_epi8(vstop, vi, stopNow);
            done = _mm256_or_si256(done, stopNow);
            vi = _mm256_add_epi32(vi, _mm256_and_si256(one, _mm256_castps_si256(sampling)));
        }
        done = _mm256_or_si256(done, _mm256_cmpgt_epi32(vi, vlast));
    }
    alignas(32) std::int32_t outI[8], outStop[8];
    _mm256_store_si256(reinterpret_cast<__m256i*>(outI), vi);
    _mm256_store_si256(reinterpret_cast<__m256i*>(outStop), vstop);
    _mm256_store_ps(cr, vcr);
    _mm256_store_ps(cg, vcg);
    _mm256_store_ps(cb, vcb);
    _mm256_store_ps(tr, vtr);
    for (int l = 0; l < count; ++l) {
        PacketLane& lane = lanes[l];
        if (lane.ray == nullptr || lane.stopped >= 0 || lane.next > lane.last) continue;
        lane.next = outI[l];
        lane.stopped = outStop[l];
        lane.acc[0] = cr[l], lane.acc[1] = cg[l], lane.acc[2] = cb[l], lane.acc[3] = tr[l];
    }
    return taken;
}

#endif

/// Whether a brick's voxel offsets fit the 32-bit gather indices.
inline bool packetFits(const hd::BrickView& v)
{
    const long span = long(v.nz - 1) * v.strideZ + long(v.ny - 1) * v.strideY + long(v.nx) + 1;
    return span < (1L << 31) - 64;
}

} // namespace vx::stages
