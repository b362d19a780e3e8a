/// @file storage/store_reader.hpp
/// @brief Opening a brick store (storage/brick_store.hpp) for rendering: every level as a
///        fast-path volume, the level geometry and the per-chunk statistics. Host only.
#pragma once

#include <memory>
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

/// @throw vx::InputError when path is not a brick store or its metadata is inconsistent
///        (level shapes, chunk sizes, stats shapes), naming the file and object.
std::unique_ptr<OpenedStore> openStore(const std::string& path);

} // namespace vx::storage
