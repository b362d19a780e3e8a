/// @file storage/brick_pyramid.hpp
/// @brief Internal to the brick store writer (storage/brick_writer.cpp): chunk-grid geometry,
///        the per-chunk statistics it assembles /stats from, and the 2x box filter between
///        levels (storage/brick_store.hpp says what the store holds). Host compilers only.
#pragma once

#include <algorithm>
#include <array>
#include <cstdint>
#include <limits>
#include <vector>

#include "storage/volume.hpp"

namespace vx::storage::brick {

inline std::int64_t ceilDiv(std::int64_t a, std::int64_t b)
{
    return (a + b - 1) / b;
}

inline std::int64_t product(const Index3& v)
{
    return v[0] * v[1] * v[2];
}

inline Index3 chunkGrid(const Index3& dims, int chunk)
{
    return {ceilDiv(dims[0], chunk), ceilDiv(dims[1], chunk), ceilDiv(dims[2], chunk)};
}

/// Voxels of chunk c: [c * C, c * C + count) with count clamped at the level's edge.
inline Index3 chunkCount(const Index3& c, const Index3& dims, int chunk)
{
    Index3 n;
    for (int a = 0; a < 3; ++a) {
        n[a] = std::min<std::int64_t>(chunk, dims[a] - c[a] * chunk);
    }
    return n;
}

/// Chunks of a cube of side 2^s chunks starting at `base`, in Morton (Z-curve) order, those
/// outside the grid n left out: neighbours in space stay neighbours in time, which keeps the
/// input's chunk cache warm.
std::vector<Index3> mortonChunks(const Index3& base, int s, const Index3& n);

/// A box of float voxels of one level held in memory: voxel v (level coordinates) sits at
/// data[((v.z - lo.z) * dims.y + (v.y - lo.y)) * dims.x + (v.x - lo.x)].
struct View {
    float* data = nullptr;
    Index3 lo{0, 0, 0};
    Index3 dims{0, 0, 0};

    float* row(std::int64_t y, std::int64_t z) const { return data + ((z - lo[2]) * dims[1] + (y - lo[1])) * dims[0]; }
};

// ---- per-chunk statistics: min/max of 8 parts, combined with the neighbours' at the end ----

/// part[mask]: the voxels whose local coordinate is 0 on every axis in mask (bit 0: x, 1: y,
/// 2: z); part[0] is the whole chunk. A chunk's apron on the high side is exactly the parts
/// `mask` of its neighbours at offset `mask`.
struct Summary {
    std::array<float, 8> lo;
    std::array<float, 8> hi;

    Summary()
    {
        lo.fill(std::numeric_limits<float>::infinity());
        hi.fill(-std::numeric_limits<float>::infinity());
    }
};
static_assert(sizeof(Summary) == 64);

struct MinMax {
    float lo = std::numeric_limits<float>::infinity();
    float hi = -std::numeric_limits<float>::infinity();
};

/// The 8 parts' min/max of chunk values v (extent n) in stored type t: integers count every
/// value, floats only the finite ones.
Summary summarize(DType t, const float* v, const Index3& n);

/// /stats of chunk c of a level whose chunk grid is g: min/max over the chunk and its
/// one-voxel apron on the high side, from its own and its neighbours' summaries (indexed
/// (z * g.y + y) * g.x + x).
MinMax chunkStats(const std::vector<Summary>& summaries, const Index3& g, const Index3& c);

/// Writes the parents of a chunk's voxels (box [lo, lo + n) of level K, lo even) into dst
/// (level K + 1): parent i averages the children 2i, 2i + 1 that exist, so an odd edge voxel
/// averages itself alone. Children are summed in double in a fixed order: deterministic bits.
void downsample(DType t, const float* src, const Index3& lo, const Index3& n, const View& dst);

} // namespace vx::storage::brick
