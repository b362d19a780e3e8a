// The brick store's level pyramid (storage/brick_store.hpp, storage/brick_pyramid.hpp): level
// geometry, Morton order of chunks, per-chunk statistics and the 2x box filter.
#include "storage/brick_pyramid.hpp"

#include <cmath>
#include <type_traits>

#include "pipeline/error.hpp"
#include "storage/brick_store.hpp"
#include "storage/float_range.hpp"

namespace vx::storage {

namespace brick {

std::vector<Index3> mortonChunks(const Index3& base, int s, const Index3& n)
{
    std::vector<Index3> out;
    const std::uint64_t count = std::uint64_t(1) << (3 * s);
    for (std::uint64_t t = 0; t < count; ++t) {
        Index3 c = base;
        for (int bit = 0; bit < s; ++bit) {
            c[0] += static_cast<std::int64_t>((t >> (3 * bit)) & 1u) << bit;
            c[1] += static_cast<std::int64_t>((t >> (3 * bit + 1)) & 1u) << bit;
            c[2] += static_cast<std::int64_t>((t >> (3 * bit + 2)) & 1u) << bit;
        }
        if (c[0] < n[0] && c[1] < n[1] && c[2] < n[2]) {
            out.push_back(c);
        }
    }
    return out;
}

namespace {

template <bool kCheckFinite> void accumulate(MinMax& m, const float* v, std::size_t n)
{
    // kCheckFinite: NaN and +-inf are skipped; else NaN fails the comparisons, infinities count.
    const auto [lo, hi] = floatRange<kCheckFinite>(v, n);
    m.lo = std::min(m.lo, lo);
    m.hi = std::max(m.hi, hi);
}

template <bool kCheckFinite> Summary summarizeT(const float* v, const Index3& n)
{
    const auto at = [&](std::int64_t x, std::int64_t y, std::int64_t z) { return v + (z * n[1] + y) * n[0] + x; };
    std::array<MinMax, 8> part;
    accumulate<kCheckFinite>(part[0], v, static_cast<std::size_t>(product(n)));
    for (std::int64_t z = 0; z < n[2]; ++z) {
        for (std::int64_t y = 0; y < n[1]; ++y) {
            accumulate<kCheckFinite>(part[1], at(0, y, z), 1); // x = 0 face
        }
        accumulate<kCheckFinite>(part[2], at(0, 0, z), static_cast<std::size_t>(n[0])); // y = 0 face
        accumulate<kCheckFinite>(part[3], at(0, 0, z), 1);                              // x = y = 0 edge
    }
    for (std::int64_t y = 0; y < n[1]; ++y) {
        accumulate<kCheckFinite>(part[4], at(0, y, 0), static_cast<std::size_t>(n[0])); // z = 0 face
        accumulate<kCheckFinite>(part[5], at(0, y, 0), 1);                              // x = z = 0 edge
    }
    accumulate<kCheckFinite>(part[6], at(0, 0, 0), static_cast<std::size_t>(n[0])); // y = z = 0 edge
    accumulate<kCheckFinite>(part[7], at(0, 0, 0), 1);
    Summary s;
    for (std::size_t i = 0; i < 8; ++i) {
        s.lo[i] = part[i].lo;
        s.hi[i] = part[i].hi;
    }
    return s;
}

bool isIntegral(DType t)
{
    return t != DType::F32 && t != DType::F64;
}

} // namespace

Summary summarize(DType t, const float* v, const Index3& n)
{
    return isIntegral(t) ? summarizeT<false>(v, n) : summarizeT<true>(v, n);
}

MinMax chunkStats(const std::vector<Summary>& summaries, const Index3& g, const Index3& c)
{
    const auto index = [&](const Index3& q) { return static_cast<std::size_t>((q[2] * g[1] + q[1]) * g[0] + q[0]); };
    const Summary& own = summaries[index(c)];
    MinMax m{own.lo[0], own.hi[0]};
    for (unsigned mask = 1; mask < 8; ++mask) {
        const Index3 q{c[0] + (mask & 1u), c[1] + ((mask >> 1) & 1u), c[2] + ((mask >> 2) & 1u)};
        if (q[0] >= g[0] || q[1] >= g[1] || q[2] >= g[2]) {
            continue;
        }
        const Summary& s = summaries[index(q)];
        m.lo = std::min(m.lo, s.lo[mask]);
        m.hi = std::max(m.hi, s.hi[mask]);
    }
    return m;
}

namespace {

// ---- the 2x box filter ----

/// The value level K + 1 stores for the mean of its children: integers round half away from
/// zero and saturate (as convertFromFloat), floats round to float32 (the working precision).
template <class T> float storedMean(double mean)
{
    if constexpr (std::is_floating_point_v<T>) {
        return static_cast<float>(mean);
    } else {
        constexpr double lo = static_cast<double>(std::numeric_limits<T>::lowest());
        constexpr double hi = static_cast<double>(std::numeric_limits<T>::max());
        return static_cast<float>(std::clamp(std::round(mean), lo, hi));
    }
}

template <class T> void downsampleT(const float* src, const Index3& lo, const Index3& n, const View& dst)
{
    const Index3 plo{lo[0] / 2, lo[1] / 2, lo[2] / 2};
    const Index3 pn{(n[0] + 1) / 2, (n[1] + 1) / 2, (n[2] + 1) / 2};
    const std::int64_t fullX = n[0] / 2;
    for (std::int64_t pz = 0; pz < pn[2]; ++pz) {
        const std::int64_t nz = std::min<std::int64_t>(2, n[2] - 2 * pz);
        for (std::int64_t py = 0; py < pn[1]; ++py) {
            const std::int64_t ny = std::min<std::int64_t>(2, n[1] - 2 * py);
            std::array<const float*, 4> rows{};
            int nrows = 0;
            for (std::int64_t dz = 0; dz < nz; ++dz) {
                for (std::int64_t dy = 0; dy < ny; ++dy) {
                    rows[static_cast<std::size_t>(nrows++)] = src + ((2 * pz + dz) * n[1] + (2 * py + dy)) * n[0];
                }
            }
            float* out = dst.row(plo[1] + py, plo[2] + pz) + (plo[0] - dst.lo[0]);
            if (nrows == 4) {
                for (std::int64_t px = 0; px < fullX; ++px) {
                    const std::int64_t x = 2 * px;
                    const double s = (static_cast<double>(rows[0][x]) + rows[0][x + 1]) +
                                     (static_cast<double>(rows[1][x]) + rows[1][x + 1]) +
                                     (static_cast<double>(rows[2][x]) + rows[2][x + 1]) +
                                     (static_cast<double>(rows[3][x]) + rows[3][x + 1]);
                    out[px] = storedMean<T>(s * 0.125);
                }
            } else {
                for (std::int64_t px = 0; px < fullX; ++px) {
                    const std::int64_t x = 2 * px;
                    double s = 0;
                    for (int r = 0; r < nrows; ++r) {
                        s += static_cast<double>(rows[static_cast<std::size_t>(r)][x]) +
                             rows[static_cast<std::size_t>(r)][x + 1];
                    }
                    out[px] = storedMean<T>(s / (2.0 * nrows));
                }
            }
            if (n[0] % 2 != 0) { // the odd last column
                const std::int64_t x = n[0] - 1;
                double s = 0;
                for (int r = 0; r < nrows; ++r) {
                    s += rows[static_cast<std::size_t>(r)][x];
                }
                out[fullX] = storedMean<T>(s / nrows);
            }
        }
    }
}

} // namespace

void downsample(DType t, const float* src, const Index3& lo, const Index3& n, const View& dst)
{
    switch (t) {
    case DType::U8:
        return downsampleT<std::uint8_t>(src, lo, n, dst);
    case DType::I8:
        return downsampleT<std::int8_t>(src, lo, n, dst);
    case DType::U16:
        return downsampleT<std::uint16_t>(src, lo, n, dst);
    case DType::I16:
        return downsampleT<std::int16_t>(src, lo, n, dst);
    case DType::U32:
        return downsampleT<std::uint32_t>(src, lo, n, dst);
    case DType::I32:
        return downsampleT<std::int32_t>(src, lo, n, dst);
    case DType::F32:
    case DType::F64:
        return downsampleT<float>(src, lo, n, dst);
    }
}


} // namespace brick

std::vector<LevelGeometry> levelPyramid(const LevelGeometry& level0, int chunk, int maxLevels)
{
    VX_CHECK(chunk >= 1);
    std::vector<LevelGeometry> levels{level0};
    const auto fits = [&](const LevelGeometry& g) {
        return g.dims[0] <= chunk && g.dims[1] <= chunk && g.dims[2] <= chunk;
    };
    while (static_cast<int>(levels.size()) <= std::max(maxLevels, 0) && !fits(levels.back())) {
        const LevelGeometry& f = levels.back();
        LevelGeometry c;
        for (int a = 0; a < 3; ++a) {
            c.dims[a] = (f.dims[a] + 1) / 2;
            c.spacing[a] = 2 * f.spacing[a];
            c.origin[a] = f.origin[a] + 0.5 * f.spacing[a];
        }
        levels.push_back(c);
    }
    return levels;
}

} // namespace vx::storage
