/// @file storage/brick_store.hpp
/// @brief The brick store that `voxstream brick` writes (DESIGN.md "Brick store"): format
///        constants, level geometry, and the writer. Host compilers only.
///
/// Layout of STORE.h5 (format version 1):
///   /levels/K   K = 0..L: 3-D dataset (nz, ny, nx) of the source dtype, chunked C^3,
///               zstd (filter 32015, cd_values[0] = level) after an optional byte shuffle
///               (filter 2); attributes spacing, origin (x, y, z) of that level.
///   /stats/K    float64 (ncz, ncy, ncx, 2): [min, max] of the finite voxels of chunk
///               (cz, cy, cx) including its one-voxel apron on the high side, i.e. voxels
///               [c * C, min((c + 1) * C, n - 1)] per axis; +inf/-inf when none is finite.
///               May be a superset (never narrower) of the exact range.
///   /           attributes format ("voxstream-brick-store"), format_version (1), chunk (C),
///               levels (L + 1), spacing, origin (of level 0), value_range [min, max],
///               source (the input as named).
///   STORE.xdmf  beside it: XDMF 3 describing every level, for ParaView and VisIt.
/// Level K + 1 is a 2x box filter of level K: dims ceil(n / 2) (odd sizes rounded up, the
/// last voxel of an odd axis averaging itself alone), spacing 2 s, origin + s / 2, until the
/// level fits in one chunk.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/error.hpp"
#include "storage/volume.hpp"

namespace vx::storage {

inline constexpr int kStoreFormatVersion = 1;
inline constexpr const char* kStoreFormatName = "voxstream-brick-store";

struct LevelGeometry {
    Index3 dims;
    Vec3d spacing;
    Vec3d origin;
};

/// Geometry of every level for a level-0 geometry and chunk size: levels[0] is level 0;
/// the last is the first level whose every axis fits in one chunk (or maxLevels + 1 entries).
std::vector<LevelGeometry> levelPyramid(const LevelGeometry& level0, int chunk, int maxLevels = 64);

struct BrickStoreOptions {
    int chunk = 64;                      ///< C: chunk edge in voxels
    int levels = -1;                     ///< total levels (1 = level 0 only); -1: auto (down to one chunk)
    int zstdLevel = 3;
    bool shuffle = false;
    std::uint64_t memoryBytes = 1ull << 30; ///< peak working memory the writer may use
    bool progress = false;               ///< progress bar on stderr
    /// Level 0's spacing and origin instead of the input's (`brick --spacing/--origin`): the
    /// store records them, and coarser levels derive theirs from them.
    std::optional<Vec3d> spacing, origin;
};

struct BrickStoreReport {
    int levels = 0;
    std::int64_t chunks = 0;
    std::uint64_t bytesIn = 0;  ///< uncompressed bytes written (all levels)
    std::uint64_t bytesOut = 0; ///< compressed bytes written
    double seconds = 0;
};

/// Writes the store at `output` (a path ending .h5/.hdf5) from any volume source, never
/// holding more than options.memoryBytes of it. Written as pipeline::AtomicFile temporaries
/// (the store and STORE.xdmf) renamed when complete: on any error, and on SIGINT, SIGTERM,
/// SIGHUP or SIGQUIT (which then end the process), the temporaries are removed and nothing is
/// left at `output`. Refuses (before any work) to overwrite the input or any file it reads.
/// @throw vx::InputError for bad options or target, vx::Error on write failure (ENOSPC included).
BrickStoreReport writeBrickStore(const VolumeSource& input, const std::string& output, const BrickStoreOptions& options);

/// True when the HDF5 file at path has the store's root attributes (cheap; no throw).
bool isBrickStore(const std::string& path) noexcept;

/// The chunk-cache capacity to give a chunked input (VolumeSource::setCacheCapacity, before
/// the first read) so that writeBrickStore stays inside options.memoryBytes: it counts this
/// much of the budget as the input's when info.chunk is set, and 0 otherwise.
std::uint64_t brickInputCacheBytes(const VolumeInfo& info, const BrickStoreOptions& options) noexcept;

} // namespace vx::storage
