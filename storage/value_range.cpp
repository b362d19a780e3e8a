// valueRange(): the stored range when there is one, else a streaming scan in bounded slabs.
#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>
#include <vector>

#include <tbb/blocked_range.h>
#include <tbb/parallel_reduce.h>

#include "storage/float_range.hpp"
#include "storage/volume.hpp"

namespace vx::storage {

namespace {

struct MinMax {
    float lo = std::numeric_limits<float>::infinity();
    float hi = -std::numeric_limits<float>::infinity();

    void merge(const MinMax& o) noexcept
    {
        lo = std::min(lo, o.lo);
        hi = std::max(hi, o.hi);
    }
};

MinMax scan(std::span<const float> values)
{
    return tbb::parallel_reduce(
        tbb::blocked_range<std::size_t>(0, values.size(), 1u << 16), MinMax{},
        [&](const tbb::blocked_range<std::size_t>& r, MinMax m) {
            const auto [lo, hi] = floatRange<true>(values.data() + r.begin(), r.size());
            m.merge(MinMax{lo, hi});
            return m;
        },
        [](MinMax a, const MinMax& b) {
            a.merge(b);
            return a;
        });
}

/// The largest box (whole z-slices when they fit, else rows, else part of a row) of at most
/// maxFloats voxels; z-slabs are aligned to the chunk depth so each chunk layer is read once.
Index3 tileShape(const VolumeInfo& info, std::int64_t maxFloats)
{
    const Index3& d = info.dims;
    if (d[0] * d[1] <= maxFloats) {
        std::int64_t nz = std::clamp<std::int64_t>(maxFloats / (d[0] * d[1]), 1, d[2]);
        if (info.chunk && nz < d[2]) {
            const std::int64_t cz = (*info.chunk)[2];
            if (cz > 0 && nz >= cz) {
                nz = nz / cz * cz;
            }
        }
        return {d[0], d[1], nz};
    }
    if (d[0] <= maxFloats) {
        return {d[0], std::clamp<std::int64_t>(maxFloats / d[0], 1, d[1]), 1};
    }
    return {maxFloats, 1, 1};
}

/// The range of a source with unwritten chunks: the written ones read chunk by chunk (each a
/// box of at most 256 MiB of floats, readLayout's bound on chunks), the fill value once for
/// the rest.
MinMax rangeOfWritten(const VolumeSource& source, const UnwrittenChunks& u)
{
    const VolumeInfo& info = source.info();
    MinMax total;
    if (std::int64_t(u.written.size()) < u.chunkCount() && std::isfinite(u.fill)) total.merge(MinMax{u.fill, u.fill});
    std::vector<float> buffer;
    for (const std::uint64_t key : u.written) {
        const auto k = std::int64_t(key);
        const Index3 ci{k % u.grid[0], (k / u.grid[0]) % u.grid[1], k / (u.grid[0] * u.grid[1])};
        Index3 lo, count;
        for (int a = 0; a < 3; ++a) {
            lo[a] = ci[a] * u.chunk[a];
            count[a] = std::min(u.chunk[a], info.dims[a] - lo[a]);
        }
        buffer.resize(std::size_t(count[0] * count[1] * count[2]));
        source.read(lo, count, buffer);
        total.merge(scan(buffer));
    }
    return total;
}

} // namespace

bool UnwrittenChunks::isWritten(const Index3& ci) const noexcept
{
    const auto key = std::uint64_t((ci[2] * grid[1] + ci[1]) * grid[0] + ci[0]);
    return std::binary_search(written.begin(), written.end(), key);
}

std::optional<float> uniformValue(const VolumeSource& source, const Index3& lo, const Index3& count)
{
    const UnwrittenChunks* u = source.unwrittenChunks();
    if (u == nullptr || count[0] <= 0 || count[1] <= 0 || count[2] <= 0) return std::nullopt;
    Index3 c0, c1;
    for (int a = 0; a < 3; ++a) {
        c0[a] = lo[a] / u->chunk[a];
        c1[a] = std::min((lo[a] + count[a] - 1) / u->chunk[a], u->grid[a] - 1);
    }
    if (!u->written.empty())
        for (std::int64_t z = c0[2]; z <= c1[2]; ++z)
            for (std::int64_t y = c0[1]; y <= c1[1]; ++y)
                for (std::int64_t x = c0[0]; x <= c1[0]; ++x)
                    if (u->isWritten({x, y, z})) return std::nullopt;
    return u->fill;
}

std::pair<double, double> valueRange(const VolumeSource& source, std::size_t maxSlabBytes)
{
    return finiteRange(source, maxSlabBytes).value_or(std::pair<double, double>{0.0, 0.0});
}

std::optional<std::pair<double, double>> finiteRange(const VolumeSource& source, std::size_t maxSlabBytes)
{
    const VolumeInfo& info = source.info();
    if (info.valueRange) {
        return *info.valueRange;
    }
    if (const UnwrittenChunks* u = source.unwrittenChunks(); u && std::int64_t(u->written.size()) < u->chunkCount()) {
        const MinMax m = rangeOfWritten(source, *u);
        if (!(m.lo <= m.hi)) return std::nullopt;
        return std::pair{double(m.lo), double(m.hi)};
    }
    const std::int64_t maxFloats = std::max<std::int64_t>(1, static_cast<std::int64_t>(maxSlabBytes / sizeof(float)));
    const Index3 tile = tileShape(info, maxFloats);
    const Index3& d = info.dims;
    std::vector<float> buffer(static_cast<std::size_t>(tile[0] * tile[1] * tile[2]));
    MinMax total;
    for (std::int64_t z = 0; z < d[2]; z += tile[2]) {
        for (std::int64_t y = 0; y < d[1]; y += tile[1]) {
            for (std::int64_t x = 0; x < d[0]; x += tile[0]) {
                const Index3 lo{x, y, z};
                const Index3 count{std::min(tile[0], d[0] - x), std::min(tile[1], d[1] - y),
                                   std::min(tile[2], d[2] - z)};
                const std::span<float> part(buffer.data(), static_cast<std::size_t>(count[0] * count[1] * count[2]));
                source.read(lo, count, part);
                total.merge(scan(part));
            }
        }
    }
    if (!(total.lo <= total.hi)) {
        return std::nullopt;
    }
    return std::pair{static_cast<double>(total.lo), static_cast<double>(total.hi)};
}

} // namespace vx::storage
