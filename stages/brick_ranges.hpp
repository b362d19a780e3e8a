/// @file stages/brick_ranges.hpp
/// @brief What values a brick and each of its macrocells hold (finite min/max, non-finite
///        voxels), measured as the brick is assembled: the data behind empty-space skipping.
///        Host compilers only.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <mutex>
#include <optional>
#include <utility>
#include <vector>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

#include "pipeline/trace.hpp"
#include "stages/frame_plan.hpp"
#include "storage/volume.hpp"

namespace vx::stages {

/// Macrocell edge in voxel cells for empty-space skipping inside a brick.
inline constexpr int kMacroCell = 8;

/// Finite value ranges of each brick and of its macrocells, kept across frames (bricks do
/// not change, the transfer function may).
struct BrickRange {
    float lo = 0, hi = 0;
    bool known = false;
    bool anyFinite = false;
    int mx = 0, my = 0, mz = 0;       ///< macrocells per axis
    std::vector<float> macroLoHi;     ///< per macrocell (x fastest): lo, hi (+inf, -inf if no finite voxel)
    std::int64_t nonFinite = 0;       ///< NaN/Inf voxels the brick owns (level 0; each voxel has one owner)
    /// Macrocell flags under the renderer's transfer function (fixed for its lifetime) and,
    /// for the CPU's 16-lane loop, their reach: worked out once a brick (knowCells), so that
    /// resident frames do not recompute them.
    std::vector<unsigned char> emptyCells, cellReach;
    std::size_t emptyCellCount = 0;
    bool cellsKnown = false;
    /// The box of macrocells that are not empty, [lo, hi] per axis (with cellsKnown and any
    /// such cell): outside it every sample adds exactly nothing (clippedBox).
    std::array<int, 3> occupiedLo{}, occupiedHi{};
};

/// measureBrick() block by block as a brick is read: each block readStrided writes (a slab of
/// partDepth() slices of a chunk's part of the brick) is measured as it is copied (copy():
/// each row loaded from the decoded chunk once, stored, and its min/max taken), or, from
/// readers that copy themselves, right after (written(), from cache), and merged in, so the
/// brick is not read back from memory for it (tools/bench/results/gpu-ooc.json has what
/// that cost). Blocks cover the brick once, so each macrocell's min/max over its blocks is
/// that over the brick (test_staging, also against the definition). The rows of each (my, mz)
/// cell pair of a block (a row on a cell boundary belongs to both sides) reduce voxel-wise
/// into its columns held in registers (finiteColumns; copied on the first pair holding them),
/// then each column reduces over each cell's span of x. Min/max alone let infinities in and
/// pass NaN over, so a block holding a non-finite voxel is measured again from dst row by row
/// (measureRows), each voxel tested and those of the owned box counted (bricks sharing an
/// apron count each once).
class BrickRangeSink final : public storage::VolumeSource::BlockSink {
public:
    BrickRangeSink(const BrickTask& t, const float* base, long strideY, long strideZ, BrickRange& r)
        : m_t(t), m_base(base), m_strideY(strideY), m_strideZ(strideZ), m_r(r)
    {
        const storage::Index3& c = t.dataCount;
        r.mx = cellCount(c[0]), r.my = cellCount(c[1]), r.mz = cellCount(c[2]);
        r.macroLoHi.resize(std::size_t(r.mx) * std::size_t(r.my) * std::size_t(r.mz) * 2);
        for (std::size_t i = 0; i < r.macroLoHi.size(); i += 2) r.macroLoHi[i] = kInf, r.macroLoHi[i + 1] = -kInf;
        for (std::size_t a = 0; a < 3; ++a) {
            m_own0[a] = t.lo[a] - t.dataLo[a];
            m_own1[a] = t.hi[a] - t.dataLo[a] + (((t.closedHi >> a) & 1) ? 1 : 0);
        }
    }

    void written(const storage::Index3& from, const storage::Index3& to) override
    {
        // (slabs of a macrocell, as partDepth() asks of readers: the cells' columns stay small)
        for (std::int64_t z0 = from[2]; z0 < to[2]; z0 += kMacroCell) {
            const storage::Index3 slabFrom{from[0], from[1], z0}, slabTo{to[0], to[1], std::min(to[2], z0 + kMacroCell)};
            // (no src: block() only reads dst)
            block(slabFrom, slabTo, nullptr, 0, 0, const_cast<float*>(m_base) + z0 * m_strideZ + from[1] * m_strideY + from[0],
                  m_strideY, m_strideZ);
        }
    }

    bool copy(const storage::Index3& from, const storage::Index3& to, const float* src, std::int64_t srcY, std::int64_t srcZ, float* dst,
              std::int64_t dstY, std::int64_t dstZ) override
    {
        block(from, to, src, srcY, srcZ, dst, dstY, dstZ);
        return true;
    }

    /// A macrocell's depth: a slab of a 64^3 chunk's part is 128 KiB, in L2 when told.
    std::int64_t partDepth() const noexcept override { return kMacroCell; }

    /// After the read: the brick's range and counts (BrickRange::known).
    void finish()
    {
        float lo = kInf, hi = -kInf;
        for (std::size_t i = 0; i < m_r.macroLoHi.size(); i += 2) {
            lo = std::min(lo, m_r.macroLoHi[i]);
            hi = std::max(hi, m_r.macroLoHi[i + 1]);
        }
        if (m_t.level == 0) m_r.nonFinite = m_bad;
        m_r.lo = lo;
        m_r.hi = hi;
        m_r.anyFinite = lo <= hi;
        m_r.known = true;
    }

private:
    static constexpr float kInf = std::numeric_limits<float>::infinity();

    /// Min/max of a row's finite voxels into lo/hi voxel by voxel; returns its non-finite voxels.
    static std::int64_t row(const float* src, std::size_t w, float* __restrict lo, float* __restrict hi)
    {
        std::size_t x = 0;
        std::int64_t bad = 0;
#if defined(__AVX2__)
        const __m256 magnitude = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fffffff));
        const __m256 largest = _mm256_set1_ps(std::numeric_limits<float>::max());
        const __m256 inf = _mm256_set1_ps(kInf), negInf = _mm256_set1_ps(-kInf);
        __m256i badLanes = _mm256_setzero_si256();
        for (; x + 8 <= w; x += 8) {
            const __m256 v = _mm256_loadu_ps(src + x);
            const __m256 finite = _mm256_cmp_ps(_mm256_and_ps(v, magnitude), largest, _CMP_LE_OQ); // false for NaN, +-inf
            // (min/max return their second operand on ties, as the loop below keeps lo/hi)
            _mm256_storeu_ps(lo + x, _mm256_min_ps(_mm256_blendv_ps(inf, v, finite), _mm256_loadu_ps(lo + x)));
            _mm256_storeu_ps(hi + x, _mm256_max_ps(_mm256_blendv_ps(negInf, v, finite), _mm256_loadu_ps(hi + x)));
            badLanes = _mm256_sub_epi32(badLanes, _mm256_andnot_si256(_mm256_castps_si256(finite), _mm256_set1_epi32(-1)));
        }
        alignas(32) std::int32_t lanes[8];
        _mm256_store_si256(reinterpret_cast<__m256i*>(lanes), badLanes);
        for (std::int32_t n : lanes) bad += n;
#endif
        for (; x < w; ++x) {
            const float v = src[x];
            const bool finite = std::fabs(v) <= std::numeric_limits<float>::max();
            const float l = lo[x], h = hi[x];
            lo[x] = finite && v < l ? v : l;
            hi[x] = finite && v > h ? v : h;
            bad += !finite;
        }
        return bad;
    }

    /// lo/hi (w floats each): the voxel-wise min/max over rows[0, n), each row loaded once and
    /// copied to copies[i] where given; false when a voxel is not finite (lo/hi are then not
    /// the ranges: min/max pass NaN over and let infinities in). Sixteen columns stay in
    /// registers over the rows, so each voxel costs one load and one store, as in a copy
    /// (row() by row, three of each: the fused pass ran at half a copy's speed).
    static bool finiteColumns(const float* const* rows, float* const* copies, int n, std::size_t w, float* lo, float* hi)
    {
        std::size_t x = 0;
        bool finite = true;
#if defined(__AVX2__)
        const __m256 inf = _mm256_set1_ps(kInf), negInf = _mm256_set1_ps(-kInf);
        __m256 nan = _mm256_setzero_ps();
        for (; x + 32 <= w; x += 32) {
            __m256 l0 = inf, l1 = inf, l2 = inf, l3 = inf, h0 = negInf, h1 = negInf, h2 = negInf, h3 = negInf;
            for (int i = 0; i < n; ++i) {
                const float* s = rows[i] + x;
                const __m256 v0 = _mm256_loadu_ps(s), v1 = _mm256_loadu_ps(s + 8), v2 = _mm256_loadu_ps(s + 16), v3 = _mm256_loadu_ps(s + 24);
                if (float* d = copies[i]) {
                    _mm256_storeu_ps(d + x, v0);
                    _mm256_storeu_ps(d + x + 8, v1);
                    _mm256_storeu_ps(d + x + 16, v2);
                    _mm256_storeu_ps(d + x + 24, v3);
                }
                // (min(v, l) is l on ties and for NaN v, as the loop below)
                l0 = _mm256_min_ps(v0, l0), l1 = _mm256_min_ps(v1, l1), l2 = _mm256_min_ps(v2, l2), l3 = _mm256_min_ps(v3, l3);
                h0 = _mm256_max_ps(v0, h0), h1 = _mm256_max_ps(v1, h1), h2 = _mm256_max_ps(v2, h2), h3 = _mm256_max_ps(v3, h3);
                nan = _mm256_or_ps(nan, _mm256_or_ps(_mm256_cmp_ps(v0, v1, _CMP_UNORD_Q), _mm256_cmp_ps(v2, v3, _CMP_UNORD_Q)));
            }
            _mm256_storeu_ps(lo + x, l0), _mm256_storeu_ps(lo + x + 8, l1), _mm256_storeu_ps(lo + x + 16, l2), _mm256_storeu_ps(lo + x + 24, l3);
            _mm256_storeu_ps(hi + x, h0), _mm256_storeu_ps(hi + x + 8, h1), _mm256_storeu_ps(hi + x + 16, h2), _mm256_storeu_ps(hi + x + 24, h3);
            // (an infinity shows in the columns)
            const __m256 lows = _mm256_min_ps(_mm256_min_ps(l0, l1), _mm256_min_ps(l2, l3));
            const __m256 highs = _mm256_max_ps(_mm256_max_ps(h0, h1), _mm256_max_ps(h2, h3));
            nan = _mm256_or_ps(nan, _mm256_or_ps(_mm256_cmp_ps(lows, negInf, _CMP_EQ_OQ), _mm256_cmp_ps(highs, inf, _CMP_EQ_OQ)));
        }
        for (; x + 8 <= w; x += 8) {
            __m256 l = inf, h = negInf;
            for (int i = 0; i < n; ++i) {
                const __m256 v = _mm256_loadu_ps(rows[i] + x);
                if (float* d = copies[i]) _mm256_storeu_ps(d + x, v);
                l = _mm256_min_ps(v, l), h = _mm256_max_ps(v, h);
                nan = _mm256_or_ps(nan, _mm256_cmp_ps(v, v, _CMP_UNORD_Q));
            }
            _mm256_storeu_ps(lo + x, l), _mm256_storeu_ps(hi + x, h);
            nan = _mm256_or_ps(nan, _mm256_or_ps(_mm256_cmp_ps(l, negInf, _CMP_EQ_OQ), _mm256_cmp_ps(h, inf, _CMP_EQ_OQ)));
        }
        finite = _mm256_movemask_ps(nan) == 0;
#endif
        for (; x < w; ++x) {
            float l = kInf, h = -kInf;
            for (int i = 0; i < n; ++i) {
                const float v = rows[i][x];
                if (copies[i]) copies[i][x] = v;
                l = v < l ? v : l;
                h = v > h ? v : h;
                finite &= v == v;
            }
            lo[x] = l, hi[x] = h;
            finite &= l != -kInf && h != kInf;
        }
        return finite;
    }
    static std::int64_t nonFinite(const float* v, std::int64_t from, std::int64_t to)
    {
        std::int64_t bad = 0;
        for (std::int64_t x = from; x < to; ++x) bad += !(std::fabs(v[x]) <= std::numeric_limits<float>::max());
        return bad;
    }

    /// Measures block [from, to) (at most two macrocells deep), each row once: its voxel-wise
    /// min/max goes into the columns of every (my, mz) cell pair holding the row (a row on a
    /// cell boundary belongs to both sides), then each column's x spans reduce to cells.
    /// src given: the rows are copied from there to dst as they are measured.
    void block(const storage::Index3& from, const storage::Index3& to, const float* src, std::int64_t srcY, std::int64_t srcZ,
               float* dst, std::int64_t dstY, std::int64_t dstZ)
    {
        std::optional<pipeline::trace::ScopedSpan> span; // (a copy's time is its reader's)
        if (!src) span.emplace("measure", m_t.id, std::size_t((to[0] - from[0]) * (to[1] - from[1]) * (to[2] - from[2])) * 4);
        const storage::Index3& c = m_t.dataCount;
        const auto [x0, x1] = cellsMeeting(from[0], to[0], m_r.mx);
        const auto [y0, y1] = cellsMeeting(from[1], to[1], m_r.my);
        const auto [z0, z1] = cellsMeeting(from[2], to[2], m_r.mz);
        const int nx = x1 - x0 + 1, ny = y1 - y0 + 1, nz = z1 - z0 + 1;
        const std::size_t w = std::size_t(to[0] - from[0]);
        thread_local std::vector<float> columns, part;
        columns.resize(std::size_t(ny) * std::size_t(nz) * 2 * w);
        part.resize(std::size_t(nx) * std::size_t(ny) * std::size_t(nz) * 2);
        std::int64_t bad = 0;
        // Cell pair by cell pair, the rows of each pair's columns in registers (copied on
        // their first pair); a block holding a non-finite voxel is measured again below,
        // from dst, row by row with the exclusions and counts (rare: NaN-free data never).
        bool finite = true;
        for (int mz = z0; mz <= z1; ++mz)
            for (int my = y0; my <= y1; ++my) {
                const float* rows[(kMacroCell + 1) * (kMacroCell + 1)];
                float* copies[(kMacroCell + 1) * (kMacroCell + 1)];
                int n = 0;
                const std::int64_t za = std::max(from[2], std::int64_t(mz) * kMacroCell), zb = std::min(to[2] - 1, cellEnd(mz, c[2]));
                const std::int64_t ya = std::max(from[1], std::int64_t(my) * kMacroCell), yb = std::min(to[1] - 1, cellEnd(my, c[1]));
                for (std::int64_t z = za; z <= zb; ++z)
                    for (std::int64_t y = ya; y <= yb; ++y) {
                        float* d = dst + (z - from[2]) * dstZ + (y - from[1]) * dstY;
                        // A row on a cell boundary is copied with the pair before it.
                        const bool first = !(z == std::int64_t(mz) * kMacroCell && mz > 0) && !(y == std::int64_t(my) * kMacroCell && my > 0);
                        rows[n] = src ? src + (z - from[2]) * srcZ + (y - from[1]) * srcY : d;
                        copies[n++] = src && first ? d : nullptr;
                    }
                float* lo = &columns[(std::size_t(mz - z0) * std::size_t(ny) + std::size_t(my - y0)) * 2 * w];
                finite &= finiteColumns(rows, copies, n, w, lo, lo + w);
            }
        if (!finite) {
            for (std::size_t i = 0; i < columns.size(); i += 2 * w) {
                std::fill(columns.begin() + std::ptrdiff_t(i), columns.begin() + std::ptrdiff_t(i + w), kInf);
                std::fill(columns.begin() + std::ptrdiff_t(i + w), columns.begin() + std::ptrdiff_t(i + 2 * w), -kInf);
            }
            bad = measureRows(from, to, z0, ny, y0, w, columns, dst, dstY, dstZ);
        }
        for (int mz = z0; mz <= z1; ++mz)
            for (int my = y0; my <= y1; ++my) {
                const float* lo = &columns[(std::size_t(mz - z0) * std::size_t(ny) + std::size_t(my - y0)) * 2 * w];
                const float* hi = lo + w;
                float* m = &part[2 * (std::size_t(mz - z0) * std::size_t(ny) + std::size_t(my - y0)) * std::size_t(nx)];
                for (int mx = x0; mx <= x1; ++mx) {
                    const std::int64_t xa = std::max(from[0], std::int64_t(mx) * kMacroCell), xb = std::min(to[0] - 1, cellEnd(mx, c[0]));
                    float cl = kInf, ch = -kInf;
                    for (std::int64_t x = xa; x <= xb; ++x) {
                        cl = std::min(cl, lo[x - from[0]]);
                        ch = std::max(ch, hi[x - from[0]]);
                    }
                    m[2 * (mx - x0)] = cl;
                    m[2 * (mx - x0) + 1] = ch;
                }
            }
        std::lock_guard<std::mutex> lock(m_mutex);
        m_bad += bad;
        for (int mz = z0; mz <= z1; ++mz)
            for (int my = y0; my <= y1; ++my) {
                const float* p = &part[2 * (std::size_t(mz - z0) * std::size_t(ny) + std::size_t(my - y0)) * std::size_t(nx)];
                float* m = &m_r.macroLoHi[2 * ((std::size_t(mz) * std::size_t(m_r.my) + std::size_t(my)) * std::size_t(m_r.mx) + std::size_t(x0))];
                for (int k = 0; k < nx; ++k) {
                    m[2 * k] = std::min(m[2 * k], p[2 * k]);
                    m[2 * k + 1] = std::max(m[2 * k + 1], p[2 * k + 1]);
                }
            }
    }
    /// The columns of block [from, to) (cells from z0, y0; ny of them along y) from dst, row by
    /// row, each voxel tested: non-finite voxels are left out of the ranges and, in the owned
    /// box at level 0, counted (returned).
    std::int64_t measureRows(const storage::Index3& from, const storage::Index3& to, int z0, int ny, int y0, std::size_t w,
                             std::vector<float>& columns, const float* dst, std::int64_t dstY, std::int64_t dstZ) const
    {
        const bool countBad = m_t.level == 0;
        const std::int64_t ownX0 = std::max(m_own0[0], from[0]), ownX1 = std::max(ownX0, std::min(m_own1[0], to[0]));
        std::int64_t bad = 0;
        // The cells of an axis holding voxel v: v / M and, on a boundary, the one before.
        const auto cellsOf = [](std::int64_t v, int cells, int first, int (&out)[2]) {
            int n = 0;
            const int m = int(v / kMacroCell);
            if (m < cells) out[n++] = m - first;
            if (v % kMacroCell == 0 && m > 0) out[n++] = m - 1 - first;
            return n;
        };
        for (std::int64_t z = from[2]; z < to[2]; ++z) {
            int zc[2];
            const int nzc = cellsOf(z, m_r.mz, z0, zc);
            for (std::int64_t y = from[1]; y < to[1]; ++y) {
                int yc[2];
                const int nyc = cellsOf(y, m_r.my, y0, yc);
                const float* d = dst + (z - from[2]) * dstZ + (y - from[1]) * dstY;
                std::int64_t rowBad = 0;
                for (int i = 0; i < nzc; ++i)
                    for (int j = 0; j < nyc; ++j) {
                        float* lo = &columns[(std::size_t(zc[i]) * std::size_t(ny) + std::size_t(yc[j])) * 2 * w];
                        rowBad = row(d, w, lo, lo + w);
                    }
                // Non-finite voxels of the owned box only (bricks sharing an apron count each once).
                if (countBad && rowBad > 0 && y >= m_own0[1] && y < m_own1[1] && z >= m_own0[2] && z < m_own1[2])
                    bad += rowBad - nonFinite(d, 0, ownX0 - from[0]) - nonFinite(d, ownX1 - from[0], to[0] - from[0]);
            }
        }
        return bad;
    }

    static int cellCount(std::int64_t n) { return int(std::max<std::int64_t>(1, (n - 1 + kMacroCell - 1) / kMacroCell)); }
    /// Last voxel of macrocell m along an axis of n voxels (measure()'s spans).
    static std::int64_t cellEnd(int m, std::int64_t n) { return std::min<std::int64_t>(std::int64_t(m) * kMacroCell + kMacroCell, n - 1); }
    /// The macrocells whose voxels meet [f, t): from the one ending at f or after, to the one holding t - 1.
    static std::pair<int, int> cellsMeeting(std::int64_t f, std::int64_t t, int cells)
    {
        return {f >= 1 ? int((f - 1) / kMacroCell) : 0, std::min(cells - 1, int((t - 1) / kMacroCell))};
    }

    const BrickTask& m_t;
    const float* m_base;
    long m_strideY, m_strideZ;
    BrickRange& m_r;
    std::int64_t m_own0[3] = {0, 0, 0}, m_own1[3] = {0, 0, 0};
    std::mutex m_mutex;
    std::int64_t m_bad = 0;
};

/// Finite min/max of every macrocell (its voxels [m * M, (m + 1) * M], boundaries included, as
/// trilinear samples inside it read them) and of the whole brick, and the non-finite voxels of
/// its owned box (level 0): one pass over an assembled brick (x fastest, rows strideY floats
/// apart, slices strideZ).
inline void measureBrick(const BrickTask& t, const float* base, long strideY, long strideZ, BrickRange& r)
{
    BrickRangeSink sink(t, base, strideY, strideZ, r);
    sink.written({0, 0, 0}, t.dataCount);
    sink.finish();
}

} // namespace vx::stages
