/// @file stages/cpu/dvr_packet.hpp
/// @brief The CPU backend's DVR inner loop for eight rays at once (AVX2), doing the
///        same arithmetic as hd::marchDvr's interior loop, lane by lane, in the same order:
///        a pixel gets the same bits from either. Host compilers only (g++ with AVX2).
///
/// Each lane keeps its own segment index, so lanes skip empty macrocells, stop early and
/// finish independently; a lane that is done runs on, masked, until the packet is done (no
/// address depends on an earlier sample's result, so samples overlap in the pipeline; the
/// corners of a sample whose cells are all the previous sample's are not loaded again). The
/// end segments of a ray (partial lengths, pow) stay scalar, in hd::marchDvr's code.
///
/// Memory access: AVX2 gathers are slow on the x86 cores this runs on, so per lane the
/// trilinear corners are four 64-bit loads (x and x + 1 of four rows) and the two
/// transfer-function entries one 256-bit load, turned into lanes by two 4x4 transposes per
/// plane (corners) and one 8x8 transpose (entries), fewer micro-ops than 16 gathers per
/// sample (tools/bench/README.md has the comparison). Macrocell look-ups are vectorized too.
///
/// Where the CPU has AVX-512, marchJobs16 (stages/cpu/dvr_packet_avx512.cpp, chosen at run time)
/// runs sixteen lanes over a tile's rays: a lane whose ray is done takes the next one, and the
/// next sample's corners are loaded before the current one is classified.
#pragma once

#if defined(__AVX2__)
#  define VX_HAVE_DVR_PACKET 1
#  include <immintrin.h>
#endif

#include <atomic>
#include <cmath>
#include <cstdint>
#include <vector>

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

/// Transfer-function entries for marchPacket: per entry i < size - 1 eight floats, 32-byte
/// aligned (one aligned load, never split across cache lines): rgbaStep[i] and
/// rgbaStep[i + 1] - rgbaStep[i] (the difference hd::TfTable::classifyStep computes).
class PacketTable {
public:
    explicit PacketTable(const hd::TfTable& tf)
    {
        const int n = tf.rgbaStep && tf.size > 1 ? tf.size - 1 : 0;
        m_store.assign(std::size_t(n) * 8 + 8, 0.0f);
        const std::size_t misalign = (reinterpret_cast<std::uintptr_t>(m_store.data()) / sizeof(float)) % 8;
        m_data = m_store.data() + (misalign ? 8 - misalign : 0);
        for (int i = 0; i < n; ++i)
            for (int c = 0; c < 4; ++c) {
                const float e0 = tf.rgbaStep[4 * i + c], e1 = tf.rgbaStep[4 * i + 4 + c];
                m_data[8 * i + c] = e0;
                m_data[8 * i + 4 + c] = e1 - e0;
            }
    }
    PacketTable(const PacketTable&) = delete; // m_data points into m_store
    PacketTable& operator=(const PacketTable&) = delete;
    const float* data() const noexcept { return m_data; }

private:
    std::vector<float> m_store;
    float* m_data = nullptr;
};

#if defined(VX_HAVE_DVR_PACKET)

/// In-register transpose of eight rows of eight floats: afterwards m[c] holds element c of
/// every row (row l in lane l).
inline void transpose8(__m256 m[8])
{
    const __m256 t0 = _mm256_unpacklo_ps(m[0], m[1]), t1 = _mm256_unpackhi_ps(m[0], m[1]);
    const __m256 t2 = _mm256_unpacklo_ps(m[2], m[3]), t3 = _mm256_unpackhi_ps(m[2], m[3]);
    const __m256 t4 = _mm256_unpacklo_ps(m[4], m[5]), t5 = _mm256_unpackhi_ps(m[4], m[5]);
    const __m256 t6 = _mm256_unpacklo_ps(m[6], m[7]), t7 = _mm256_unpackhi_ps(m[6], m[7]);
    const __m256 s0 = _mm256_shuffle_ps(t0, t2, 0x44), s1 = _mm256_shuffle_ps(t0, t2, 0xEE);
    const __m256 s2 = _mm256_shuffle_ps(t1, t3, 0x44), s3 = _mm256_shuffle_ps(t1, t3, 0xEE);
    const __m256 s4 = _mm256_shuffle_ps(t4, t6, 0x44), s5 = _mm256_shuffle_ps(t4, t6, 0xEE);
    const __m256 s6 = _mm256_shuffle_ps(t5, t7, 0x44), s7 = _mm256_shuffle_ps(t5, t7, 0xEE);
    m[0] = _mm256_permute2f128_ps(s0, s4, 0x20), m[4] = _mm256_permute2f128_ps(s0, s4, 0x31);
    m[1] = _mm256_permute2f128_ps(s1, s5, 0x20), m[5] = _mm256_permute2f128_ps(s1, s5, 0x31);
    m[2] = _mm256_permute2f128_ps(s2, s6, 0x20), m[6] = _mm256_permute2f128_ps(s2, s6, 0x31);
    m[3] = _mm256_permute2f128_ps(s3, s7, 0x20), m[7] = _mm256_permute2f128_ps(s3, s7, 0x31);
}

/// Two 4x4 transposes, one per 128-bit half: r[k] holds row k in its low half and row
/// k + 4 in its high half; afterwards r[c] holds element c of rows 0-3 (low) and 4-7 (high),
/// that is of every row in lane order.
inline void transpose4x2(__m256 r[4])
{
    const __m256 t0 = _mm256_unpacklo_ps(r[0], r[1]), t1 = _mm256_unpackhi_ps(r[0], r[1]);
    const __m256 t2 = _mm256_unpacklo_ps(r[2], r[3]), t3 = _mm256_unpackhi_ps(r[2], r[3]);
    r[0] = _mm256_shuffle_ps(t0, t2, 0x44), r[1] = _mm256_shuffle_ps(t0, t2, 0xEE);
    r[2] = _mm256_shuffle_ps(t1, t3, 0x44), r[3] = _mm256_shuffle_ps(t1, t3, 0xEE);
}

/// Marches the interior segments of up to eight lanes; cells.empty == nullptr: no skipping.
/// tfPairs: PacketTable(tf).data().
/// Returns the number of samples evaluated; each lane's next/stopped/acc are updated.
/// The brick's voxel offsets must fit in int32 (see packetFits).
inline long marchPacket(PacketLane* lanes, int count, const hd::SegmentGrid<float>& g, const hd::BrickView& view,
                        const hd::TfTable& tf, const float* tfPairs, float stopT, const hd::MacroCells& cells)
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
    const bool pairs = sx == 1; // x-neighbours adjacent in memory (not a one-voxel-wide brick)
    const float* table = tfPairs;
    long taken = 0;

    // Macrocell look-up of all lanes at once (hd::MacroCells::emptyAt, same operations).
    const bool skipping = cells.empty != nullptr;
    const __m256 cellSize = _mm256_set1_ps(float(cells.size));
    // x / d for a power of two d is x * (1 / d) exactly (both round the same real number),
    // and a multiply is cheaper: the cell size and the level scales are powers of two.
    const auto pow2 = [](float d) {
        int e;
        return d != 0 && std::isfinite(d) && std::frexp(d, &e) == 0.5f && std::isnormal(1.0f / d);
    };
    const bool cellPow2 = pow2(float(cells.size));
    const __m256 cellInv = _mm256_set1_ps(1.0f / float(cells.size));
    const bool scalePow2 = pow2(cells.scale[0]) && pow2(cells.scale[1]) && pow2(cells.scale[2]);
    const auto quot = [](__m256 x, __m256 d, bool exact, __m256 inv) { return exact ? _mm256_mul_ps(x, inv) : _mm256_div_ps(x, d); };
    const __m256 big = _mm256_set1_ps(1e30f);
    const __m256 ddirs[3] = {vdx, vdy, vdz};
    const __m256 dinvs[3] = {_mm256_load_ps(ix_), _mm256_load_ps(iy_), _mm256_load_ps(iz_)};
    const auto lookUp = [&](__m256 u, const __m256 p[3], __m256& exitU) {
        const int ns[3] = {cells.nx, cells.ny, cells.nz};
        __m256i ci[3];
        __m256 exit = big;
        for (int ax = 0; ax < 3; ++ax) {
            const __m256 sc = _mm256_set1_ps(cells.scale[ax]), of = _mm256_set1_ps(cells.offset[ax]), lo = _mm256_set1_ps(cells.lo[ax]);
            const __m256 local = quot(_mm256_sub_ps(_mm256_add_ps(_mm256_mul_ps(p[ax], sc), of), lo), cellSize, cellPow2, cellInv);
            __m256i c = _mm256_cvttps_epi32(_mm256_floor_ps(local));
            c = _mm256_max_epi32(zero, _mm256_min_epi32(c, _mm256_set1_epi32(ns[ax] - 1)));
            ci[ax] = c;
            const __m256 pos = _mm256_cmp_ps(ddirs[ax], _mm256_setzero_ps(), _CMP_GT_OQ);
            const __m256i face = _mm256_add_epi32(c, _mm256_and_si256(one, _mm256_castps_si256(pos)));
            const __m256 far = quot(
                _mm256_sub_ps(_mm256_add_ps(lo, _mm256_cvtepi32_ps(_mm256_mullo_epi32(face, _mm256_set1_epi32(cells.size)))), of), sc,
                scalePow2, _mm256_set1_ps(1.0f / cells.scale[ax]));
            const __m256 cand = _mm256_min_ps(_mm256_add_ps(u, _mm256_mul_ps(_mm256_sub_ps(far, p[ax]), dinvs[ax])), exit);
            exit = _mm256_blendv_ps(exit, cand, _mm256_cmp_ps(ddirs[ax], _mm256_setzero_ps(), _CMP_NEQ_OQ));
        }
        exitU = exit;
        const __m256i cell = _mm256_add_epi32(
            _mm256_mullo_epi32(_mm256_add_epi32(_mm256_mullo_epi32(ci[2], _mm256_set1_epi32(cells.ny)), ci[1]), _mm256_set1_epi32(cells.nx)), ci[0]);
        alignas(32) std::int32_t ids[8];
        _mm256_store_si256(reinterpret_cast<__m256i*>(ids), cell);
        int m = 0;
        for (int l = 0; l < 8; ++l) m |= (cells.empty[ids[l]] != 0) << l;
        const __m256i bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
        return _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(m), bits), bits));
    };
    const __m256 skipBias = _mm256_set1_ps(1e-4f * g.dt), skipCap = _mm256_set1_ps(2e9f);
    __m256 vox[8] = {};                      // the last sample's trilinear corners, per lane
    __m256i voxBase = _mm256_set1_epi32(-1); // their base offsets (none yet: offsets are >= 0)

    // Every lane's index runs on, done or not (so that no address depends on an earlier
    // sample's result, only the accumulators do); viOut keeps the index at which it got done.
    __m256i viOut = vi;
    const __m256i vlast1 = _mm256_add_epi32(vlast, one);
    const auto finish = [&](__m256i now) {
        viOut = _mm256_blendv_epi8(viOut, vi, _mm256_andnot_si256(done, now));
        done = _mm256_or_si256(done, now);
    };
    for (;;) {
        if (_mm256_movemask_epi8(done) == -1) break;
        __m256 active = _mm256_castsi256_ps(_mm256_xor_si256(done, _mm256_set1_epi32(-1)));
        __m256 u = _mm256_add_ps(first, _mm256_mul_ps(_mm256_sub_ps(_mm256_cvtepi32_ps(vi), half), dt));
        __m256 px = _mm256_add_ps(vex, _mm256_mul_ps(vdx, u));
        __m256 py = _mm256_add_ps(vey, _mm256_mul_ps(vdy, u));
        __m256 pz = _mm256_add_ps(vez, _mm256_mul_ps(vdz, u));
        if (skipping) {
            // Lanes past their checkAt look their macrocell up, as hd::marchDvr does; a lane in
            // an empty cell jumps past it and looks again at once, so that it samples in this
            // iteration all the same (its samples and their order are hd::marchDvr's).
            // Lanes past their last segment look no more (a lane that stopped at ert still
            // does: its index only feeds addresses, and it stays in the brick's cells).
            const auto inRange = [&] { return _mm256_castsi256_ps(_mm256_cmpgt_epi32(vlast1, vi)); };
            __m256 look = _mm256_and_ps(inRange(), _mm256_cmp_ps(u, checkAt, _CMP_GE_OQ));
            while (_mm256_movemask_ps(look)) {
                const __m256 p[3] = {px, py, pz};
                __m256 exitU;
                const __m256 emptyHere = lookUp(u, p, exitU);
                const __m256 emptyLanes = _mm256_and_ps(look, emptyHere);
                // Non-empty lanes that looked: the next look-up is at the cell's exit.
                checkAt = _mm256_blendv_ps(checkAt, exitU, _mm256_andnot_ps(emptyHere, look));
                if (!_mm256_movemask_ps(emptyLanes)) break;
                // First sample at or past the exit, less a hair; at least the next one.
                const __m256 next = _mm256_ceil_ps(_mm256_add_ps(_mm256_div_ps(_mm256_sub_ps(_mm256_sub_ps(exitU, skipBias), first), dt), half));
                __m256i j = _mm256_cvttps_epi32(next);
                j = _mm256_castps_si256(_mm256_blendv_ps(_mm256_castsi256_ps(j), _mm256_castsi256_ps(_mm256_add_epi32(vlast, one)),
                                                         _mm256_cmp_ps(next, skipCap, _CMP_GT_OQ)));
                const __m256i skipped = _mm256_max_epi32(j, _mm256_add_epi32(vi, one));
                vi = _mm256_castps_si256(_mm256_blendv_ps(_mm256_castsi256_ps(vi), _mm256_castsi256_ps(skipped), emptyLanes));
                finish(_mm256_cmpgt_epi32(vi, vlast));
                active = _mm256_castsi256_ps(_mm256_xor_si256(done, _mm256_set1_epi32(-1)));
                u = _mm256_add_ps(first, _mm256_mul_ps(_mm256_sub_ps(_mm256_cvtepi32_ps(vi), half), dt));
                px = _mm256_add_ps(vex, _mm256_mul_ps(vdx, u));
                py = _mm256_add_ps(vey, _mm256_mul_ps(vdy, u));
                pz = _mm256_add_ps(vez, _mm256_mul_ps(vdz, u));
                look = _mm256_and_ps(_mm256_and_ps(emptyLanes, inRange()), _mm256_cmp_ps(u, checkAt, _CMP_GE_OQ));
            }
        }
        const __m256 sampling = active;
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
            // Lanes that are done sample on (inside the brick: the cell indices are clamped)
            // and are masked out below; not masking their addresses keeps the loads of the
            // next sample independent of this one's result.
            // v000 v100 v010 v110 v001 v101 v011 v111 of every lane; kept across samples: when
            // no lane changed cell (a step of half a voxel stays in one cell about every other
            // sample) the corners are those of the previous sample, not loaded again.
            const bool sameCells = _mm256_movemask_epi8(_mm256_cmpeq_epi32(base, voxBase)) == -1;
            voxBase = base;
            if (sameCells) {
                // vox[] still holds these corners
            } else if (pairs) {
                // Scalar loads beat gathers here: per lane the x-neighbours (x, x + 1) of the
                // four rows, 64 bits each, then one transpose.
                alignas(32) std::int32_t bi[8];
                _mm256_store_si256(reinterpret_cast<__m256i*>(bi), base);
                // Rows (x, x + 1 at y and y + 1) per lane and plane, lanes l and l + 4 in one
                // register: two 4x4 transposes per plane, no lane-crossing shuffles.
                const auto row = [&](int l, int plane) {
                    const float* q = data + bi[l] + plane;
                    return _mm_loadh_pi(_mm_castsi128_ps(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(q))),
                                        reinterpret_cast<const __m64*>(q + sy));
                };
                for (int l = 0; l < 4; ++l) {
                    vox[l] = _mm256_insertf128_ps(_mm256_castps128_ps256(row(l, 0)), row(l + 4, 0), 1);
                    vox[l + 4] = _mm256_insertf128_ps(_mm256_castps128_ps256(row(l, sz)), row(l + 4, sz), 1);
                }
                transpose4x2(vox);
                transpose4x2(vox + 4);
            } else {
                const auto at = [&](int offset) { return _mm256_i32gather_ps(data + offset, base, 4); };
                vox[0] = at(0), vox[1] = at(sx), vox[2] = at(sy), vox[3] = at(sy + sx);
                vox[4] = at(sz), vox[5] = at(sz + sx), vox[6] = at(sz + sy), vox[7] = at(sz + sy + sx);
            }
            const __m256 v000 = vox[0], v100 = vox[1], v010 = vox[2], v110 = vox[3];
            const __m256 v001 = vox[4], v101 = vox[5], v011 = vox[6], v111 = vox[7];
            const auto lerp = [](__m256 a, __m256 b, __m256 w) { return _mm256_add_ps(a, _mm256_mul_ps(_mm256_sub_ps(b, a), w)); };
            const __m256 c00 = lerp(v000, v100, fx), c10 = lerp(v010, v110, fx);
            const __m256 c01 = lerp(v001, v101, fx), c11 = lerp(v011, v111, fx);
            const __m256 c0 = lerp(c00, c10, fy), c1 = lerp(c01, c11, fy);
            const __m256 v = lerp(c0, c1, fz);
            // NaN, +-Inf: transparent (v - v is 0 only for a finite v, as hd::finiteValue)
            const __m256 use = _mm256_and_ps(sampling, _mm256_cmp_ps(_mm256_sub_ps(v, v), _mm256_setzero_ps(), _CMP_EQ_OQ));
            __m256 f = _mm256_mul_ps(_mm256_sub_ps(v, tlo), tscale);
            f = _mm256_min_ps(_mm256_max_ps(f, _mm256_setzero_ps()), tmax);
            // NaN v: max gives its second operand, 0; +-Inf are clamped: a valid entry always.
            __m256i ti = _mm256_min_epi32(_mm256_cvttps_epi32(f), tcap);
            const __m256 w = _mm256_sub_ps(f, _mm256_cvtepi32_ps(ti));
            // Entries i and i + 1 are eight consecutive floats: one load per lane, one transpose.
            alignas(32) std::int32_t tis[8];
            _mm256_store_si256(reinterpret_cast<__m256i*>(tis), ti);
            __m256 ent[8];
            for (int l = 0; l < 8; ++l) ent[l] = _mm256_load_ps(table + 8 * tis[l]);
            transpose8(ent);
            // a + (b - a) w with b - a from the table (the same float as computed here)
            const auto lerpD = [](__m256 e, __m256 d, __m256 t) { return _mm256_add_ps(e, _mm256_mul_ps(d, t)); };
            const __m256 r = lerpD(ent[0], ent[4], w), gg = lerpD(ent[1], ent[5], w), b = lerpD(ent[2], ent[6], w),
                         a = lerpD(ent[3], ent[7], w);
            const __m256 wt = _mm256_and_ps(_mm256_mul_ps(vtr, a), use);
            vcr = _mm256_add_ps(vcr, _mm256_mul_ps(wt, r));
            vcg = _mm256_add_ps(vcg, _mm256_mul_ps(wt, gg));
            vcb = _mm256_add_ps(vcb, _mm256_mul_ps(wt, b));
            vtr = _mm256_blendv_ps(vtr, _mm256_sub_ps(vtr, wt), use);
            const __m256i stopNow = _mm256_castps_si256(_mm256_and_ps(use, _mm256_cmp_ps(vtr, vstopT, _CMP_LE_OQ)));
            vstop = _mm256_blendv_epi8(vstop, vi, stopNow);
            vi = _mm256_add_epi32(vi, one);
            finish(_mm256_or_si256(stopNow, _mm256_cmpgt_epi32(vi, vlast)));
        }
    }
    alignas(32) std::int32_t outI[8], outStop[8];
    _mm256_store_si256(reinterpret_cast<__m256i*>(outI), viOut);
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

/// The rays of one pixel tile that have interior segments to march, structure of arrays (the
/// 16-lane loop loads them with expand): job j is one ray. Each array is padded by 16 entries
/// so that vector loads at any job index stay inside it.
struct PacketJobs {
    static constexpr int kCapacity = 256;
    static constexpr int kPadded = kCapacity + 16;
    int count = 0;
    const hd::RaySetup<float>* ray[kCapacity];
    alignas(64) float ex[kPadded], ey[kPadded], ez[kPadded];
    alignas(64) float dx[kPadded], dy[kPadded], dz[kPadded];
    alignas(64) float ix[kPadded], iy[kPadded], iz[kPadded];
    alignas(64) std::int32_t next[kPadded]; ///< in: first interior segment; out: where the ray got done
    alignas(64) std::int32_t last[kPadded]; ///< last interior segment it may take (inclusive)
    alignas(64) std::int32_t stopped[kPadded]; ///< out: segment where it reached ert, or -1
    alignas(64) float acc[4][kPadded]; ///< premultiplied rgb, transmittance (in and out)

    /// Adds a ray whose interior segments [next, last] are to be marched (next <= last).
    void add(const hd::RaySetup<float>& r, int nextSeg, int lastSeg, const float a[4])
    {
        const int j = count++;
        ray[j] = &r;
        ex[j] = r.enter.x, ey[j] = r.enter.y, ez[j] = r.enter.z;
        dx[j] = r.dir.x, dy[j] = r.dir.y, dz[j] = r.dir.z;
        ix[j] = r.invDir.x, iy[j] = r.invDir.y, iz[j] = r.invDir.z;
        next[j] = nextSeg, last[j] = lastSeg, stopped[j] = -1;
        for (int c = 0; c < 4; ++c) acc[c][j] = a[c];
    }
};

#if defined(VX_HAVE_DVR_PACKET16)
/// Free lanes at which marchJobs16 hands finished rays back and takes new ones.
inline constexpr int kJobsRefill = 4;

/// Rays per voxel column of a brick below which marchJobs16 prefetches corner rows: where
/// neighbouring rays share few cache lines (a large volume seen whole), the lines a ray
/// reaches are cold; where they share many, the hardware prefetchers and the tile's other
/// rays have them in cache and the prefetches only cost. The threshold lies between the
/// benchmark scenes' cases (tools/bench/README.md).
inline constexpr double kPrefetchRaysPerColumn = 1.2;

/// Marches every job of `jobs` (marchPacket's arithmetic, same bits) sixteen lanes at a time
/// with AVX-512 (stages/cpu/dvr_packet_avx512.cpp): a lane whose ray is done takes the next job,
/// so lanes stay busy however long each ray runs. Call it only where widestPacketLanes() is 16.
/// prefetch: fetch each lane's corner rows a few samples ahead (see kPrefetchRaysPerColumn;
/// the same bits either way). Returns the number of samples evaluated; next/stopped/acc of
/// each job are updated.
long marchJobs16(PacketJobs& jobs, const hd::SegmentGrid<float>& g, const hd::BrickView& view, const hd::TfTable& tf,
                 const float* tfPairs, float stopT, const hd::MacroCells& cells, bool prefetch);

/// Set-up of up to sixteen consecutive pixels of one image row against one brick, done by
/// setupRow16: which rays the brick takes and their segment range [a, b] of n segments.
struct RowSetup16 {
    std::uint32_t take = 0;   ///< bit l: lane l is cast, with a[l], b[l], n[l]
    std::uint32_t scalar = 0; ///< bit l: undecided, the caller runs the scalar set-up
    alignas(64) std::int32_t a[16], b[16], n[16];
};

/// DvrMapper::cast's per-pixel set-up (the !(length > 0) and depth tests, SegmentGrid::count,
/// hd::ownedRange, the opaque test at mid(a)) for rays[0, count), count <= 16, with the grid g
/// of every pixel (no jitter): the same float operations per lane in the same order, so the
/// same decisions and indices. ownedRange's trimming loops look at four candidates per end;
/// lanes that need more come back in `scalar`. opaqueU[l] is rays[l]'s pixel. AVX-512 only.
void setupRow16(const hd::RaySetup<float>* rays, const std::atomic<float>* opaqueU, int count, float nearT,
                const hd::BrickBox<float>& box, const hd::SegmentGrid<float>& g, RowSetup16& out);
#endif

/// Lanes of the widest CPU DVR packet loop this CPU runs: 16 where marchJobs16 is built and
/// the CPU has AVX-512 F, VL, DQ and BW, else 8 (the AVX2 marchPacket). Thread-safe.
int widestPacketLanes() noexcept;

/// Whether a brick's voxel offsets fit the 32-bit gather indices.
inline bool packetFits(const hd::BrickView& v)
{
    const long span = long(v.nz - 1) * v.strideZ + long(v.ny - 1) * v.strideY + long(v.nx) + 1;
    return span < (1L << 31) - 64;
}

} // namespace vx::stages
