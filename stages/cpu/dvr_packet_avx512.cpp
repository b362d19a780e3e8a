/// @file stages/cpu/dvr_packet_avx512.cpp
/// @brief marchJobs16: stages::marchPacket's loop on sixteen lanes with AVX-512 (F, VL, DQ,
///        BW), the same arithmetic lane by lane, so a pixel gets hd::marchDvr's bits.
///        Compiled alone with AVX-512 enabled (stages/CMakeLists.txt) and called only where
///        the CPU has it (widestPacketLanes()); host compilers only.
///
/// Lanes do not wait for each other: a lane whose ray is done hands it back and takes the
/// next job (once kJobsRefill lanes are free: fewer hand-overs), so rays of very different
/// lengths keep most lanes busy, where sixteen fixed rays leave them idle behind the longest.
/// Corners are loaded per lane and row as one 64-bit masked broadcast (no shuffle uop) and
/// deinterleaved by two-source permutes, cheaper than 64-bit gathers.
///
/// Where the volume is far larger than the caches a brick's lines are cold when a ray first
/// reaches them: the loop then prefetches each lane's corner rows six samples ahead (every
/// other sample, only lines it has not just prefetched). Where a brick has more rays than
/// voxel columns the lines are in cache and the prefetches only cost: the caller says which
/// (kPrefetchRaysPerColumn).
///
/// setupRow16 does DvrMapper::cast's per-pixel set-up against a brick (count, ownedRange, the
/// depth and opaque tests) for sixteen pixels of a row, the same float operations per lane:
/// pixel by pixel, the set-up is a large share of a frame whose rays are short.
///
/// Only intrinsics and data members of the shared structs are used here, and every helper is
/// internal: no inline function of a shared header is instantiated with AVX-512 code, which
/// the linker could otherwise pick for the AVX2 callers.
#include "stages/cpu/dvr_packet.hpp"

#if defined(VX_HAVE_DVR_PACKET16)

// GCC 12 warns about the intrinsics' own _mm512_undefined_*() once inlined (GCC PR 105593).
#if defined(__GNUC__) && !defined(__clang__)
#  pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <immintrin.h>

#include <cstddef>
#include <cstdint>
#include <cstring>

namespace vx::stages {
namespace {

inline __m512 floorPs(__m512 x) { return _mm512_roundscale_ps(x, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC); }
inline __m512 ceilPs(__m512 x) { return _mm512_roundscale_ps(x, _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC); }
inline __m512 lerp(__m512 a, __m512 b, __m512 w) { return _mm512_add_ps(a, _mm512_mul_ps(_mm512_sub_ps(b, a), w)); }

bool isPow2(float d)
{
    int e;
    return d != 0 && std::isfinite(d) && std::frexp(d, &e) == 0.5f && std::isnormal(1.0f / d);
}

/// Eight rows of eight floats in each 256-bit half of m[0..7] (row l low, row l + 8 high)
/// -> m[c] holds element c of rows 0-15 in lane order.
inline void transpose8x2(__m512 m[8])
{
    const __m512 t0 = _mm512_unpacklo_ps(m[0], m[1]), t1 = _mm512_unpackhi_ps(m[0], m[1]);
    const __m512 t2 = _mm512_unpacklo_ps(m[2], m[3]), t3 = _mm512_unpackhi_ps(m[2], m[3]);
    const __m512 t4 = _mm512_unpacklo_ps(m[4], m[5]), t5 = _mm512_unpackhi_ps(m[4], m[5]);
    const __m512 t6 = _mm512_unpacklo_ps(m[6], m[7]), t7 = _mm512_unpackhi_ps(m[6], m[7]);
    const __m512 s0 = _mm512_shuffle_ps(t0, t2, 0x44), s1 = _mm512_shuffle_ps(t0, t2, 0xEE);
    const __m512 s2 = _mm512_shuffle_ps(t1, t3, 0x44), s3 = _mm512_shuffle_ps(t1, t3, 0xEE);
    const __m512 s4 = _mm512_shuffle_ps(t4, t6, 0x44), s5 = _mm512_shuffle_ps(t4, t6, 0xEE);
    const __m512 s6 = _mm512_shuffle_ps(t5, t7, 0x44), s7 = _mm512_shuffle_ps(t5, t7, 0xEE);
    // 128-bit blocks: out0 = a0 b0 a2 b2, out1 = a1 b1 a3 b3 (per 256-bit half: rows 0-3, 4-7)
    const __m512i lo = _mm512_setr_epi32(0, 1, 2, 3, 16, 17, 18, 19, 8, 9, 10, 11, 24, 25, 26, 27);
    const __m512i hi = _mm512_setr_epi32(4, 5, 6, 7, 20, 21, 22, 23, 12, 13, 14, 15, 28, 29, 30, 31);
    m[0] = _mm512_permutex2var_ps(s0, lo, s4), m[4] = _mm512_permutex2var_ps(s0, hi, s4);
    m[1] = _mm512_permutex2var_ps(s1, lo, s5), m[5] = _mm512_permutex2var_ps(s1, hi, s5);
    m[2] = _mm512_permutex2var_ps(s2, lo, s6), m[6] = _mm512_permutex2var_ps(s2, hi, s6);
    m[3] = _mm512_permutex2var_ps(s3, lo, s7), m[7] = _mm512_permutex2var_ps(s3, hi, s7);
}

} // namespace

/// Samples a lane takes before they are classified (see the loop).
constexpr int kBlock = 8;

long marchJobs16(PacketJobs& jobs, const hd::SegmentGrid<float>& g, const hd::BrickView& view, const hd::TfTable& tf,
                 const float* tfPairs, float stopT, const hd::MacroCells& cells, bool prefetch)
{
    const int jobCount = jobs.count;
    // Per-lane ray state; a lane with no job (or a finished one) is set in `done`.
    __m512 vex = _mm512_setzero_ps(), vey = vex, vez = vex, vdx = vex, vdy = vex, vdz = vex;
    __m512 dinvs[3] = {vex, vex, vex};
    __m512i vi = _mm512_setzero_si512(), vlast = _mm512_set1_epi32(-1), jobId = vi;
    __m512 vcr = vex, vcg = vex, vcb = vex, vtr = _mm512_set1_ps(1.0f);
    __m512i vstop = _mm512_set1_epi32(-1);
    __mmask16 done = 0xFFFF, live = 0;
    __m512 checkAt = _mm512_set1_ps(-1.0f);
    int nextJob = 0;

    const __m512 first = _mm512_set1_ps(g.first), dt = _mm512_set1_ps(g.dt), half = _mm512_set1_ps(0.5f);
    const __m512 lox = _mm512_set1_ps(view.lo.x), loy = _mm512_set1_ps(view.lo.y), loz = _mm512_set1_ps(view.lo.z);
    const __m512i zero = _mm512_setzero_si512(), one = _mm512_set1_epi32(1), minusOne = _mm512_set1_epi32(-1);
    const __m512i mx = _mm512_set1_epi32(view.nx > 1 ? view.nx - 2 : 0), my = _mm512_set1_epi32(view.ny > 1 ? view.ny - 2 : 0),
                  mz = _mm512_set1_epi32(view.nz > 1 ? view.nz - 2 : 0);
    const int sx = view.nx > 1 ? 1 : 0, sy = view.ny > 1 ? int(view.strideY) : 0, sz = view.nz > 1 ? int(view.strideZ) : 0;
    const __m512i vsy = _mm512_set1_epi32(int(view.strideY)), vsz = _mm512_set1_epi32(int(view.strideZ));
    const __m512 tlo = _mm512_set1_ps(tf.lo), tscale = _mm512_set1_ps(tf.scale);
    const __m512 tmax = _mm512_set1_ps(float(tf.size - 1));
    const __m512i tcap = _mm512_set1_epi32(tf.size - 2);
    const __m512 vstopT = _mm512_set1_ps(stopT);
    const float* data = view.data;
    const bool pairs = sx == 1;
    const float* table = tfPairs;
    long taken = 0;

    // Macrocell look-up of all lanes at once (hd::MacroCells::emptyAt, same operations; see
    // marchPacket for the power-of-two quotients).
    const bool skipping = cells.empty != nullptr;
    const __m512 cellSize = _mm512_set1_ps(float(cells.size));
    const bool cellPow2 = isPow2(float(cells.size));
    const __m512 cellInv = _mm512_set1_ps(1.0f / float(cells.size));
    const bool scalePow2 = isPow2(cells.scale[0]) && isPow2(cells.scale[1]) && isPow2(cells.scale[2]);
    const __m512 big = _mm512_set1_ps(1e30f);
    const int ns[3] = {cells.nx, cells.ny, cells.nz};
    struct Look {
        __mmask16 empty;
        __m512 exitU;
    };
    // Flags of the lanes in `look` only (the others' are not used): about two lanes a look-up
    // reach a new macrocell, and sixteen flag loads each time were the loop's scalar hot spot.
    // Reach (hd::MacroCells::reach): a lane goes on to the faces of the cube of cells within
    // reach - 1 of its own, all of its kind, before it looks again: fewer look-ups and skips
    // than cell by cell, for the same samples.
    const unsigned char* reach = cells.reach;
    const auto lookUp = [&](__m512 u, const __m512 p[3], __mmask16 look) __attribute__((always_inline)) {
        const __m512 ddirs[3] = {vdx, vdy, vdz};
        __m512i ci[3];
        for (int ax = 0; ax < 3; ++ax) {
            const __m512 sc = _mm512_set1_ps(cells.scale[ax]), of = _mm512_set1_ps(cells.offset[ax]), lo = _mm512_set1_ps(cells.lo[ax]);
            const __m512 num = _mm512_sub_ps(_mm512_add_ps(_mm512_mul_ps(p[ax], sc), of), lo);
            const __m512 local = cellPow2 ? _mm512_mul_ps(num, cellInv) : _mm512_div_ps(num, cellSize);
            __m512i c = _mm512_cvttps_epi32(floorPs(local));
            ci[ax] = _mm512_max_epi32(zero, _mm512_min_epi32(c, _mm512_set1_epi32(ns[ax] - 1)));
        }
        const __m512i cell = _mm512_add_epi32(
            _mm512_mullo_epi32(_mm512_add_epi32(_mm512_mullo_epi32(ci[2], _mm512_set1_epi32(cells.ny)), ci[1]), _mm512_set1_epi32(cells.nx)), ci[0]);
        alignas(64) std::int32_t ids[16];
        _mm512_store_si512(ids, cell);
        unsigned m = 0;
        __m512i dv = one;
        for (unsigned b = look; b; b &= b - 1) {
            const int l = __builtin_ctz(b);
            m |= unsigned(cells.empty[ids[l]] != 0) << l;
            if (reach) dv = _mm512_mask_set1_epi32(dv, __mmask16(1u << l), int(reach[ids[l]]));
        }
        __m512 exit = big;
        for (int ax = 0; ax < 3; ++ax) {
            const __m512 sc = _mm512_set1_ps(cells.scale[ax]), of = _mm512_set1_ps(cells.offset[ax]), lo = _mm512_set1_ps(cells.lo[ax]);
            const __m512i c = ci[ax];
            const __mmask16 pos = _mm512_cmp_ps_mask(ddirs[ax], _mm512_setzero_ps(), _CMP_GT_OQ);
            // The far face of the cube of cells within reach - 1 of the lane's cell
            const __m512i face = _mm512_mask_add_epi32(_mm512_add_epi32(_mm512_sub_epi32(c, dv), one), pos, c, dv);
            const __m512 fnum = _mm512_sub_ps(_mm512_add_ps(lo, _mm512_cvtepi32_ps(_mm512_mullo_epi32(face, _mm512_set1_epi32(cells.size)))), of);
            const __m512 far = scalePow2 ? _mm512_mul_ps(fnum, _mm512_set1_ps(1.0f / cells.scale[ax])) : _mm512_div_ps(fnum, sc);
            const __m512 cand = _mm512_min_ps(_mm512_add_ps(u, _mm512_mul_ps(_mm512_sub_ps(far, p[ax]), dinvs[ax])), exit);
            exit = _mm512_mask_mov_ps(exit, _mm512_cmp_ps_mask(ddirs[ax], _mm512_setzero_ps(), _CMP_NEQ_OQ), cand);
        }
        return Look{__mmask16(m), exit};
    };
    const __m512 skipBias = _mm512_set1_ps(1e-4f * g.dt), skipCap = _mm512_set1_ps(2e9f);
    // The last sample's corners (v000 v100 v010 v110 v001 v101 v011 v111) and their base offsets.
    __m512 vox[8] = {};
    __m512i voxBase = minusOne;
    // Rows of (x, x + 1) pairs as 64-bit elements, lanes 0-7 and 8-15: row r = (y, z) offsets
    // 0, sy, sz, sz + sy; deinterleaved into vox by one two-source permute per corner.
    const __m512i evens = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
    const __m512i odds = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
    const __m512i iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    const int rowOff[4] = {0, sy, sz, sz + sy};

    struct Cell {
        __m512 fx, fy, fz;
        __m512i base;
    };
    // The cell of each lane's sample (clamped into the brick) and the weights in it.
    const auto cellOf = [&](__m512 px, __m512 py, __m512 pz) __attribute__((always_inline)) {
        const __m512 x = _mm512_sub_ps(px, lox), y = _mm512_sub_ps(py, loy), z = _mm512_sub_ps(pz, loz);
        __m512i xi = _mm512_cvttps_epi32(floorPs(x)), yi = _mm512_cvttps_epi32(floorPs(y)), zi = _mm512_cvttps_epi32(floorPs(z));
        xi = _mm512_max_epi32(zero, _mm512_min_epi32(xi, mx));
        yi = _mm512_max_epi32(zero, _mm512_min_epi32(yi, my));
        zi = _mm512_max_epi32(zero, _mm512_min_epi32(zi, mz));
        return Cell{_mm512_sub_ps(x, _mm512_cvtepi32_ps(xi)), _mm512_sub_ps(y, _mm512_cvtepi32_ps(yi)), _mm512_sub_ps(z, _mm512_cvtepi32_ps(zi)),
                    _mm512_add_epi32(_mm512_add_epi32(_mm512_mullo_epi32(zi, vsz), _mm512_mullo_epi32(yi, vsy)), xi)};
    };
    // vox = v000 v100 v010 v110 v001 v101 v011 v111 of every lane's cell; rows keeps the
    // (x, x + 1) pairs they came from, so that only the lanes whose cell changed load again
    // (at half a voxel a step, about half of them per sample).
    __m512i rows[8] = {};
    constexpr int kReloadAll = 12; // from this many lanes on, the unrolled loop over all of them
    const auto loadCorners = [&](__m512i base, __mmask16 lanes) __attribute__((always_inline)) {
        if (pairs) {
            // Per lane and row one 64-bit load (x, x + 1), merged into its element by a masked
            // broadcast (no shuffle); AVX-512 gathers are slower here.
            alignas(64) std::int32_t bi[16];
            _mm512_store_si512(bi, base);
            const auto lane = [&](int r2, int l, const float* q) __attribute__((always_inline)) {
                for (int r = 0; r < 4; ++r) {
                    long long pair;
                    std::memcpy(&pair, q + rowOff[r], 8);
                    rows[2 * r + r2] = _mm512_mask_set1_epi64(rows[2 * r + r2], __mmask8(1u << l), pair);
                }
            };
            if (__builtin_popcount(unsigned(lanes)) >= kReloadAll) {
                for (int l = 0; l < 8; ++l) {
                    lane(0, l, data + bi[l]);
                    lane(1, l, data + bi[l + 8]);
                }
            } else {
                for (unsigned m = unsigned(lanes) & 0xFFu; m; m &= m - 1) lane(0, __builtin_ctz(m), data + bi[__builtin_ctz(m)]);
                for (unsigned m = unsigned(lanes) >> 8; m; m &= m - 1) lane(1, __builtin_ctz(m), data + bi[8 + __builtin_ctz(m)]);
            }
            for (int r = 0; r < 4; ++r) {
                vox[2 * r] = _mm512_permutex2var_ps(_mm512_castsi512_ps(rows[2 * r]), evens, _mm512_castsi512_ps(rows[2 * r + 1]));
                vox[2 * r + 1] = _mm512_permutex2var_ps(_mm512_castsi512_ps(rows[2 * r]), odds, _mm512_castsi512_ps(rows[2 * r + 1]));
            }
        } else {
            const auto at = [&](int k, int offset) { vox[k] = _mm512_mask_i32gather_ps(vox[k], lanes, base, data + offset, 4); };
            at(0, 0), at(1, sx), at(2, sy), at(3, sy + sx);
            at(4, sz), at(5, sz + sx), at(6, sz + sy), at(7, sz + sy + sx);
        }
    };

    // Software prefetch (see the file comment): every other sample, the rows of the sample
    // kPrefetchAhead ahead, per lane whose row-0 cache line changed since the last prefetch.
    constexpr int kPrefetchAhead = 6;
    const __m512i vAhead = _mm512_set1_epi32(kPrefetchAhead);
    // Voxel offset -> cache-line index: (offset + misalignment of data in floats) / 16.
    const __m512i lineBias = _mm512_set1_epi32(int((reinterpret_cast<std::uintptr_t>(data) / sizeof(float)) % 16));
    __m512i prefetchedLine = minusOne;
    bool prefetchNow = false;
    __m512i viOut = vi;
    // The cell of each lane's next sample, worked out for the corner loads ahead: this
    // iteration's own, for the lanes that only stepped since (not those refilled or skipped).
    Cell carried{vex, vex, vex, zero};
    __mmask16 carriedValid = 0;
    for (;;) {
        if (__builtin_popcount(unsigned(done)) >= kJobsRefill || done == 0xFFFF) {
            // Hand finished lanes back, then give free lanes the next jobs (in job order).
            const unsigned out = done & live;
            if (out) {
                alignas(64) std::int32_t id[16], nx[16], st[16];
                alignas(64) float acc[4][16];
                _mm512_store_si512(id, jobId);
                _mm512_store_si512(nx, viOut);
                _mm512_store_si512(st, vstop);
                _mm512_store_ps(acc[0], vcr);
                _mm512_store_ps(acc[1], vcg);
                _mm512_store_ps(acc[2], vcb);
                _mm512_store_ps(acc[3], vtr);
                for (unsigned m = out; m; m &= m - 1) {
                    const int l = __builtin_ctz(m), j = id[l];
                    jobs.next[j] = nx[l];
                    jobs.stopped[j] = st[l];
                    for (int c = 0; c < 4; ++c) jobs.acc[c][j] = acc[c][l];
                }
                live = __mmask16(live & ~out);
            }
            if (nextJob < jobCount) {
                const int free = __builtin_popcount(unsigned(done));
                const int k = free < jobCount - nextJob ? free : jobCount - nextJob;
                const __mmask16 in = __mmask16(_pdep_u32((1u << k) - 1u, done));
                const auto take = [&](__m512 v, const float* a) { return _mm512_mask_expand_ps(v, in, _mm512_loadu_ps(a + nextJob)); };
                const auto takeI = [&](__m512i v, const std::int32_t* a) {
                    return _mm512_mask_expand_epi32(v, in, _mm512_loadu_si512(a + nextJob));
                };
                vex = take(vex, jobs.ex), vey = take(vey, jobs.ey), vez = take(vez, jobs.ez);
                vdx = take(vdx, jobs.dx), vdy = take(vdy, jobs.dy), vdz = take(vdz, jobs.dz);
                dinvs[0] = take(dinvs[0], jobs.ix), dinvs[1] = take(dinvs[1], jobs.iy), dinvs[2] = take(dinvs[2], jobs.iz);
                vcr = take(vcr, jobs.acc[0]), vcg = take(vcg, jobs.acc[1]), vcb = take(vcb, jobs.acc[2]), vtr = take(vtr, jobs.acc[3]);
                vi = takeI(vi, jobs.next), vlast = takeI(vlast, jobs.last);
                jobId = _mm512_mask_expand_epi32(jobId, in, _mm512_add_epi32(iota, _mm512_set1_epi32(nextJob)));
                vstop = _mm512_mask_mov_epi32(vstop, in, minusOne);
                voxBase = _mm512_mask_mov_epi32(voxBase, in, minusOne);
                checkAt = _mm512_mask_mov_ps(checkAt, in, _mm512_set1_ps(-1.0f));
                viOut = _mm512_mask_mov_epi32(viOut, in, vi);
                carriedValid = __mmask16(carriedValid & ~in);
                nextJob += k;
                live = __mmask16(live | in);
                done = __mmask16((done & ~in) | (in & _mm512_cmpgt_epi32_mask(vi, vlast)));
            }
            if (done == 0xFFFF) break;
        }
        // A block of up to kBlock samples a lane: first their values (skipping, corners,
        // interpolation), then their classification and compositing. The table look-ups of a
        // block depend on none of each other nor on the next block's corner loads, so they
        // overlap, where one sample at a time waits for each. A ray that
        // stops early in a block leaves the rest of its values unused.
        alignas(64) float values[kBlock][16];
        alignas(64) std::int32_t sampleAt[kBlock][16];
        __mmask16 sampledLanes[kBlock];
        int block = 0;
        for (; block < kBlock; ++block) {
            __mmask16 active = __mmask16(~done);
            __m512 u = _mm512_add_ps(first, _mm512_mul_ps(_mm512_sub_ps(_mm512_cvtepi32_ps(vi), half), dt));
            const auto positionAt = [&](__m512 at, __m512 p[3]) __attribute__((always_inline)) {
                p[0] = _mm512_add_ps(vex, _mm512_mul_ps(vdx, at));
                p[1] = _mm512_add_ps(vey, _mm512_mul_ps(vdy, at));
                p[2] = _mm512_add_ps(vez, _mm512_mul_ps(vdz, at));
            };
            if (skipping) {
                // As in marchPacket: lanes past their checkAt look their macrocell up; a lane in
                // an empty cell jumps past it and looks again at once.
                __mmask16 look = _mm512_cmple_epi32_mask(vi, vlast) & _mm512_cmp_ps_mask(u, checkAt, _CMP_GE_OQ);
                while (look) {
                    __m512 p[3];
                    positionAt(u, p);
                    const Look lk = lookUp(u, p, look);
                    const __mmask16 emptyLanes = look & lk.empty;
                    checkAt = _mm512_mask_mov_ps(checkAt, __mmask16(look & ~lk.empty), lk.exitU);
                    if (!emptyLanes) break;
                    const __m512 next =
                        ceilPs(_mm512_add_ps(_mm512_div_ps(_mm512_sub_ps(_mm512_sub_ps(lk.exitU, skipBias), first), dt), half));
                    __m512i j = _mm512_cvttps_epi32(next);
                    j = _mm512_mask_mov_epi32(j, _mm512_cmp_ps_mask(next, skipCap, _CMP_GT_OQ), _mm512_add_epi32(vlast, one));
                    const __m512i skipped = _mm512_max_epi32(j, _mm512_add_epi32(vi, one));
                    vi = _mm512_mask_mov_epi32(vi, emptyLanes, skipped);
                    const __mmask16 now = _mm512_cmpgt_epi32_mask(vi, vlast);
                    viOut = _mm512_mask_mov_epi32(viOut, __mmask16(now & ~done), vi);
                    done |= now;
                    active = __mmask16(~done);
                    carriedValid = __mmask16(carriedValid & ~emptyLanes);
                    u = _mm512_add_ps(first, _mm512_mul_ps(_mm512_sub_ps(_mm512_cvtepi32_ps(vi), half), dt));
                    look = emptyLanes & _mm512_cmple_epi32_mask(vi, vlast) & _mm512_cmp_ps_mask(u, checkAt, _CMP_GE_OQ);
                }
            }
            const __mmask16 sampling = active;
            if (!sampling) break;
            Cell cell = carried;
            if (const __mmask16 fresh = sampling & ~carriedValid) {
                __m512 p[3];
                positionAt(u, p);
                const Cell own = cellOf(p[0], p[1], p[2]);
                cell.fx = _mm512_mask_mov_ps(cell.fx, fresh, own.fx);
                cell.fy = _mm512_mask_mov_ps(cell.fy, fresh, own.fy);
                cell.fz = _mm512_mask_mov_ps(cell.fz, fresh, own.fz);
                cell.base = _mm512_mask_mov_epi32(cell.base, fresh, own.base);
            }
            if (const __mmask16 stale = sampling & _mm512_cmpneq_epi32_mask(cell.base, voxBase)) {
                // Not the corners loaded ahead (the first sample, a skip or a new job)
                loadCorners(cell.base, stale);
                voxBase = _mm512_mask_mov_epi32(voxBase, stale, cell.base);
            }
            const __m512 fx = cell.fx, fy = cell.fy, fz = cell.fz;
            // vox: v000 v100 v010 v110 v001 v101 v011 v111
            const __m512 c00 = lerp(vox[0], vox[1], fx), c10 = lerp(vox[2], vox[3], fx);
            const __m512 c01 = lerp(vox[4], vox[5], fx), c11 = lerp(vox[6], vox[7], fx);
            const __m512 c0 = lerp(c00, c10, fy), c1 = lerp(c01, c11, fy);
            const __m512 v = lerp(c0, c1, fz);
            {
                // The next sample's corners, loaded now so that the loads overlap this sample's
                // interpolation and the block's classification (software pipelining; no address
                // depends on a result). A skip or a new job makes the next sample load its own.
                const __m512 un = _mm512_add_ps(first, _mm512_mul_ps(_mm512_sub_ps(_mm512_cvtepi32_ps(_mm512_add_epi32(vi, one)), half), dt));
                const Cell nextCell = cellOf(_mm512_add_ps(vex, _mm512_mul_ps(vdx, un)), _mm512_add_ps(vey, _mm512_mul_ps(vdy, un)),
                                             _mm512_add_ps(vez, _mm512_mul_ps(vdz, un)));
                if (const __mmask16 moved = sampling & _mm512_cmpneq_epi32_mask(nextCell.base, voxBase)) {
                    loadCorners(nextCell.base, moved);
                    voxBase = _mm512_mask_mov_epi32(voxBase, moved, nextCell.base);
                }
                carried = nextCell;
                carriedValid = 0xFFFF;
            }
            prefetchNow = prefetch && !prefetchNow;
            if (prefetchNow) {
                // At a step of up to half a voxel a sample's cell moves at most one voxel per axis
                // in two samples, and a cell's corners span two: every other sample covers the rows
                // (a hint only: a larger step just prefetches less of what it reads). The cell is
                // clamped into the brick, so every address is the brick's.
                const __m512 up =
                    _mm512_add_ps(first, _mm512_mul_ps(_mm512_sub_ps(_mm512_cvtepi32_ps(_mm512_add_epi32(vi, vAhead)), half), dt));
                const Cell ahead = cellOf(_mm512_add_ps(vex, _mm512_mul_ps(vdx, up)), _mm512_add_ps(vey, _mm512_mul_ps(vdy, up)),
                                          _mm512_add_ps(vez, _mm512_mul_ps(vdz, up)));
                const __m512i line = _mm512_srli_epi32(_mm512_add_epi32(ahead.base, lineBias), 4);
                const unsigned fresh = unsigned(_mm512_cmpneq_epi32_mask(line, prefetchedLine)) & unsigned(__mmask16(~done));
                prefetchedLine = line;
                if (fresh) {
                    alignas(64) std::int32_t at[16];
                    _mm512_store_si512(at, ahead.base);
                    for (unsigned m = fresh; m; m &= m - 1) {
                        const float* q = data + at[__builtin_ctz(m)];
                        for (int r = 0; r < 4; ++r) _mm_prefetch(reinterpret_cast<const char*>(q + rowOff[r]), _MM_HINT_T0);
                    }
                }
            }
            _mm512_store_ps(values[block], v);
            _mm512_store_si512(sampleAt[block], vi);
            sampledLanes[block] = sampling;
            vi = _mm512_add_epi32(vi, one);
            const __mmask16 now = _mm512_cmpgt_epi32_mask(vi, vlast);
            viOut = _mm512_mask_mov_epi32(viOut, __mmask16(now & ~done), vi);
            done |= now;
        }
        __mmask16 stopped = 0; // lanes whose ray reached ert in this block
        for (int k = 0; k < block; ++k) {
            const __mmask16 sampling = __mmask16(sampledLanes[k] & ~stopped);
            taken += __builtin_popcount(unsigned(sampling));
            const __m512 v = _mm512_load_ps(values[k]);
            // NaN, +-Inf: transparent (v - v is 0 only for a finite v, as hd::finiteValue)
            const __mmask16 use = sampling & _mm512_cmp_ps_mask(_mm512_sub_ps(v, v), _mm512_setzero_ps(), _CMP_EQ_OQ);
            __m512 f = _mm512_mul_ps(_mm512_sub_ps(v, tlo), tscale);
            f = _mm512_min_ps(_mm512_max_ps(f, _mm512_setzero_ps()), tmax);
            const __m512i ti = _mm512_min_epi32(_mm512_cvttps_epi32(f), tcap);
            const __m512 w = _mm512_sub_ps(f, _mm512_cvtepi32_ps(ti));
            alignas(64) std::int32_t tis[16];
            _mm512_store_si512(tis, ti);
            __m512 ent[8];
            for (int l = 0; l < 8; ++l)
                ent[l] = _mm512_insertf32x8(_mm512_castps256_ps512(_mm256_load_ps(table + 8 * tis[l])), _mm256_load_ps(table + 8 * tis[l + 8]), 1);
            transpose8x2(ent);
            const auto lerpD = [](__m512 e, __m512 d, __m512 t) { return _mm512_add_ps(e, _mm512_mul_ps(d, t)); };
            const __m512 r = lerpD(ent[0], ent[4], w), gg = lerpD(ent[1], ent[5], w), b = lerpD(ent[2], ent[6], w),
                         a = lerpD(ent[3], ent[7], w);
            const __m512 wt = _mm512_maskz_mul_ps(use, vtr, a);
            vcr = _mm512_add_ps(vcr, _mm512_mul_ps(wt, r));
            vcg = _mm512_add_ps(vcg, _mm512_mul_ps(wt, gg));
            vcb = _mm512_add_ps(vcb, _mm512_mul_ps(wt, b));
            vtr = _mm512_mask_sub_ps(vtr, use, vtr, wt);
            const __mmask16 stopNow = use & _mm512_cmp_ps_mask(vtr, vstopT, _CMP_LE_OQ);
            const __m512i at = _mm512_load_si512(sampleAt[k]);
            vstop = _mm512_mask_mov_epi32(vstop, stopNow, at);
            viOut = _mm512_mask_mov_epi32(viOut, stopNow, _mm512_add_epi32(at, one));
            stopped |= stopNow;
        }
        done |= stopped;
    }
    return taken;
}

namespace {

/// The ray fields setupRow16 reads, sixteen lanes (gathered from consecutive RaySetups).
struct RayLanes {
    __m512 enter[3], dir[3], extent[3];
    __m512 length;
};

/// hd::clampv(v, lo, hi) per lane: v < lo ? lo : (v > hi ? hi : v).
inline __m512 clampPs(__m512 v, __m512 lo, __m512 hi)
{
    const __m512 r = _mm512_mask_mov_ps(v, _mm512_cmp_ps_mask(v, hi, _CMP_GT_OQ), hi);
    return _mm512_mask_mov_ps(r, _mm512_cmp_ps_mask(v, lo, _CMP_LT_OQ), lo);
}

/// 0.5 * (grid.start(i) + grid.end(i, n, length)) per lane (float(i) is exact here).
inline __m512 midPs(__m512i i, __m512i n, __m512 length, __m512 first, __m512 dt)
{
    const __m512i one = _mm512_set1_epi32(1);
    const __m512 s = _mm512_add_ps(first, _mm512_mul_ps(_mm512_cvtepi32_ps(_mm512_sub_epi32(i, one)), dt));
    const __m512 start = _mm512_mask_mov_ps(s, _mm512_cmpeq_epi32_mask(i, _mm512_setzero_si512()), _mm512_setzero_ps());
    const __m512 e = _mm512_add_ps(first, _mm512_mul_ps(_mm512_cvtepi32_ps(i), dt));
    const __m512 end = _mm512_mask_mov_ps(e, _mm512_cmpge_epi32_mask(_mm512_add_epi32(i, one), n), length);
    return _mm512_mul_ps(_mm512_set1_ps(0.5f), _mm512_add_ps(start, end));
}

/// box.owns(ray.at(u)) per lane, for the lanes of m.
inline __mmask16 ownsAt(__mmask16 m, const RayLanes& r, __m512 u, const hd::BrickBox<float>& box)
{
    for (int a = 0; a < 3 && m; ++a) {
        const __m512 v = clampPs(_mm512_add_ps(r.enter[a], _mm512_mul_ps(r.dir[a], u)), _mm512_setzero_ps(), r.extent[a]);
        m = _mm512_mask_cmp_ps_mask(m, v, _mm512_set1_ps(box.lo[a]), _CMP_NLT_UQ);
        if ((box.closedHi >> a) & 1)
            m = _mm512_mask_cmp_ps_mask(m, v, _mm512_set1_ps(box.hi[a]), _CMP_NGT_UQ);
        else
            m = _mm512_mask_cmp_ps_mask(m, v, _mm512_set1_ps(box.hi[a]), _CMP_LT_OQ);
    }
    return m;
}

/// hd::SegmentGrid::segmentAt per lane.
inline __m512i segmentAtPs(__m512 u, __m512 first, __m512 dt)
{
    const __m512i s = _mm512_add_epi32(_mm512_set1_epi32(1), _mm512_cvttps_epi32(floorPs(_mm512_div_ps(_mm512_sub_ps(u, first), dt))));
    return _mm512_mask_mov_epi32(s, _mm512_cmp_ps_mask(u, first, _CMP_LT_OQ), _mm512_setzero_si512());
}

} // namespace

void setupRow16(const hd::RaySetup<float>* rays, const std::atomic<float>* opaqueU, int count, float nearT,
                const hd::BrickBox<float>& box, const hd::SegmentGrid<float>& g, RowSetup16& out)
{
    static_assert(sizeof(hd::RaySetup<float>) == 14 * sizeof(float), "RaySetup<float>: 14 packed floats");
    static_assert(sizeof(std::atomic<float>) == sizeof(float), "atomic<float> is a plain float");
    constexpr int kWindow = 4; // candidates per end of ownedRange's trimming loops
    const __mmask16 live = count >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << count) - 1);
    const float* base = reinterpret_cast<const float*>(rays);
    const __m512i idx = _mm512_mullo_epi32(_mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
                                           _mm512_set1_epi32(14));
    const auto field = [&](std::size_t offset) {
        return _mm512_mask_i32gather_ps(_mm512_setzero_ps(), live, idx, base + offset / sizeof(float), 4);
    };
    const __m512 zero = _mm512_setzero_ps(), first = _mm512_set1_ps(g.first), dt = _mm512_set1_ps(g.dt);
    RayLanes r;
    r.length = field(offsetof(hd::RaySetup<float>, length));
    // if (!(ray.length > 0)) continue; if (ray.tEnter + stopU < nearT) continue;
    __mmask16 m = _mm512_mask_cmp_ps_mask(live, r.length, zero, _CMP_GT_OQ);
    out.take = out.scalar = 0;
    if (!m) return;
    // Relaxed loads of the atomics (plain 32-bit loads on x86, as in the scalar code).
    const __m512 stopU = _mm512_maskz_loadu_ps(live, reinterpret_cast<const float*>(opaqueU));
    const __m512 tEnter = field(offsetof(hd::RaySetup<float>, tEnter));
    m = _mm512_mask_cmp_ps_mask(m, _mm512_add_ps(tEnter, stopU), _mm512_set1_ps(nearT), _CMP_NLT_UQ);
    if (!m) return;
    // n = grid.count(length); length > 0 on every lane of m.
    const __m512 L = r.length;
    __m512i n = _mm512_add_epi32(_mm512_set1_epi32(1), _mm512_cvttps_epi32(ceilPs(_mm512_div_ps(_mm512_sub_ps(L, first), dt))));
    n = _mm512_mask_mov_epi32(n, _mm512_cmp_ps_mask(L, first, _CMP_LE_OQ), _mm512_set1_epi32(1));
    // hd::ownedRange: the candidate interval.
    const float eps = 1e-3f;
    __m512 ua = zero, ub = L;
    // Every ray that meets the volume has its frame's extent (hd::setupRay), and invDir is
    // 1 / dir where dir is not 0 (the only lanes that use it): one broadcast and a division
    // instead of two gathers an axis (gathers were most of this function's time).
    const hd::RaySetup<float>& anyRay = rays[__builtin_ctz(unsigned(m))];
    const float extent[3] = {anyRay.extent.x, anyRay.extent.y, anyRay.extent.z}; // (members: no shared inline function here)
    for (int a = 0; a < 3; ++a) {
        const std::size_t o = sizeof(float) * std::size_t(a);
        r.enter[a] = field(offsetof(hd::RaySetup<float>, enter) + o);
        r.dir[a] = field(offsetof(hd::RaySetup<float>, dir) + o);
        r.extent[a] = _mm512_set1_ps(extent[a]);
        const __m512 inv = _mm512_div_ps(_mm512_set1_ps(1.0f), r.dir[a]);
        const __m512 lo = _mm512_set1_ps(box.lo[a] - eps), hi = _mm512_set1_ps(box.hi[a] + eps);
        const __mmask16 flat = _mm512_mask_cmp_ps_mask(m, r.dir[a], zero, _CMP_EQ_OQ);
        if (flat) {
            const __m512 v = clampPs(r.enter[a], zero, r.extent[a]);
            const __mmask16 out0 = _mm512_mask_cmp_ps_mask(flat, v, lo, _CMP_LT_OQ) | _mm512_mask_cmp_ps_mask(flat, v, hi, _CMP_GT_OQ);
            m &= __mmask16(~out0);
        }
        const __mmask16 slope = m & __mmask16(~flat);
        __m512 ta = _mm512_mul_ps(_mm512_sub_ps(lo, r.enter[a]), inv), tb = _mm512_mul_ps(_mm512_sub_ps(hi, r.enter[a]), inv);
        const __mmask16 swap = _mm512_cmp_ps_mask(ta, tb, _CMP_GT_OQ);
        const __m512 t0 = _mm512_mask_mov_ps(ta, swap, tb), t1 = _mm512_mask_mov_ps(tb, swap, ta);
        ua = _mm512_mask_mov_ps(ua, _mm512_mask_cmp_ps_mask(slope, ua, t0, _CMP_LT_OQ), t0); // maxv(ua, ta)
        ub = _mm512_mask_mov_ps(ub, _mm512_mask_cmp_ps_mask(slope, t1, ub, _CMP_LT_OQ), t1); // minv(ub, tb)
    }
    m = _mm512_mask_cmp_ps_mask(m, ub, ua, _CMP_NLT_UQ); // if (ub < ua) return false
    if (!m) return;
    const __m512i two = _mm512_set1_epi32(2), one = _mm512_set1_epi32(1);
    const __m512i a0 = _mm512_max_epi32(_mm512_sub_epi32(segmentAtPs(ua, first, dt), two), _mm512_setzero_si512());
    const __m512i b0 = _mm512_min_epi32(_mm512_add_epi32(segmentAtPs(ub, first, dt), two), _mm512_sub_epi32(n, one));
    // while (a <= b && !owns(a)) ++a;
    __m512i va = a0;
    __mmask16 pending = m, scalar = 0;
    for (int k = 0; k < kWindow && pending; ++k) {
        const __m512i i = _mm512_add_epi32(a0, _mm512_set1_epi32(k));
        const __mmask16 inRange = _mm512_mask_cmple_epi32_mask(pending, i, b0);
        m &= __mmask16(~(pending & ~inRange)); // a > b: the brick owns none
        const __mmask16 hit = ownsAt(inRange, r, midPs(i, n, L, first, dt), box);
        va = _mm512_mask_mov_epi32(va, hit, i);
        pending = inRange & __mmask16(~hit);
    }
    scalar |= pending;
    m &= __mmask16(~pending);
    // while (b >= a && !owns(b)) --b; stops at a at the latest (a is owned).
    __m512i vb = b0;
    pending = m;
    for (int k = 0; k < kWindow && pending; ++k) {
        const __m512i i = _mm512_sub_epi32(b0, _mm512_set1_epi32(k));
        const __mmask16 hit = ownsAt(pending, r, midPs(i, n, L, first, dt), box);
        vb = _mm512_mask_mov_epi32(vb, hit, i);
        pending &= __mmask16(~hit);
    }
    scalar |= pending;
    m &= __mmask16(~pending);
    // if (stopU < mid(a)) continue;
    m = _mm512_mask_cmp_ps_mask(m, stopU, midPs(va, n, L, first, dt), _CMP_NLT_UQ);
    out.take = m;
    out.scalar = scalar;
    _mm512_store_si512(out.a, va);
    _mm512_store_si512(out.b, vb);
    _mm512_store_si512(out.n, n);
}

} // namespace vx::stages

#endif
