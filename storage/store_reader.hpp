/// @file storage/store_reader.hpp
/// @brief Opening a brick store (storage/brick_store.hpp) for rendering: every level as a
///        fast-path volume, the level geometry and the per-chunk statistics. Host only.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "storage/brick_store.hpp"
#include "storage/volume.hpp"

namespace vx::storage {

struct OpenedStore {
    std::string path;
    int chunk = 0;
    std::vector<std::unique_ptr<VolumeSource>> levels; ///< /levels/0 .. /levels/L
    std::vector<LevelGeometry> geometry;               ///< of each level, from its attributes
    /// Per level: (lo, hi) per chunk, x fastest ((cz * ncy + cy) * ncx + cx), apron included.
    std::vector<std::vector<float>> stats;
    std::vector<Index3> chunkGrid; ///< chunks per axis of each level
};

/// The store's metadata checks, one function per object, before openStore trusts or sizes
/// anything from it (exposed for tests and tests/fuzz). Each throws vx::InputError naming what.
namespace store_checks {

/// Most chunks one level may have: its statistics (16 bytes a chunk) are read whole, and a
/// frame plans a task per brick. 2^24 chunks of 64^3 is a 16384^3 level.
inline constexpr std::int64_t kMaxChunksPerLevel = std::int64_t(1) << 24;

struct Root {
    int chunk = 0;
    int levels = 0;
};
/// Root attributes format_version, chunk and levels as stored (any numeric type, read as double).
Root checkRoot(double formatVersion, double chunk, double levels, const std::string& path);

/// Level k's shape and chunking (x, y, z) against the store's chunk and, for k > 0, the shape of
/// level k - 1 (it must halve it, odd sizes rounded up). Returns the level's chunk grid.
Index3 checkLevel(const std::string& name, int k, const Index3& dims, const std::optional<Index3>& chunk,
                  const Index3* parentDims, int storeChunk);

/// /stats/K's stored shape (ncz, ncy, ncx, 2) against the level's chunk grid (x, y, z).
void checkStatsShape(const std::string& context, std::span<const std::uint64_t> shape, const Index3& grid);

/// Per-chunk (lo, hi) as stored, to float rounded outward: no NaN, lo <= hi unless the chunk has
/// no finite voxel (lo = +inf, hi = -inf).
std::vector<float> statsToFloat(std::span<const double> values, const std::string& context);

/// /stats/K against level K's value_range attribute (levelName: where it is): the writer
/// derives one from the other, so the finite statistics span exactly [lo, hi], and a level
/// with no finite statistic stores [0, 0]. Statistics that claim every chunk empty (or
/// narrower) where the level's range says otherwise are refused here, before any frame
/// skips what they would hide.
void checkStatsRange(const std::string& context, std::span<const double> values,
                     const std::optional<std::pair<double, double>>& levelRange, const std::string& levelName);

/// Level k's spacing and origin against level k - 1's, as the pyramid derives them: twice the
/// spacing, the origin half a finer voxel further.
void checkLevelGeometry(const std::string& name, const LevelGeometry& level, const LevelGeometry& parent);

} // namespace store_checks

/// options apply to every level (dims and dtype must be unset: a store describes itself).
/// @throw vx::InputError when path is not a brick store or its metadata is inconsistent
///        (level shapes, chunk sizes, stats shapes), naming the file and object.
std::unique_ptr<OpenedStore> openStore(const std::string& path, const OpenOptions& options = {});

} // namespace vx::storage
