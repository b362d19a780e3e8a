/// @file stages/memory_budget.hpp
/// @brief How a memory budget (the CLI's --memory) is spent: the frame's per-pixel buffers
///        first, then the volume, held in memory as assembled bricks or streamed through chunk
///        caches. Host compilers only.
///
/// What the budget covers, per rank: the frame's image and every buffer kept per pixel
/// (frameBytesPerPixel), the bricks held in memory (a volume whose float32 copy fits half of
/// what the frame leaves) and the chunk caches of every level. What it does not cover: the
/// fragments of a frame (one record per pixel per brick its ray takes something from, sorted
/// once: FrameMemory::bytesPerFragment each), the bricks in flight (--slots of them) and the
/// decoders' buffers.
#pragma once

#include <cstdint>
#include <vector>

#include "stages/render.hpp"
#include "storage/volume.hpp"

namespace vx::stages {

/// The host memory a frame holds whatever the volume.
struct FrameMemory {
    /// Bytes per pixel: the float image, the ray table and per-pixel stop state (CPU), the
    /// reduced pixels with their sort offsets, and the 8-bit copy a PNG is written from.
    std::uint64_t bytesPerPixel = 0;
    std::uint64_t bytesPerFragment = 0; ///< a fragment as the reducer sorts it (not in the budget)
    std::uint64_t pixels = 0;
    std::uint64_t bytes() const noexcept { return bytesPerPixel * pixels; }
};

/// The frame options.camera describes (its size, technique and early-termination scope), on
/// the CPU backend (which keeps more per pixel than CUDA's host side) and one rank.
FrameMemory frameMemory(const RenderOptions& options, int width, int height);

/// @throw vx::InputError when a width x height frame's buffers exceed budget bytes, saying
///        what they need and the largest frame of that shape that fits.
void checkFrameMemory(const RenderOptions& options, int width, int height, std::uint64_t budget);

/// Chunk bytes a level's cache needs so that a frame decodes each chunk once: bricks go front
/// to back, and a brick's high-side apron reaches into the next chunk along each axis, whose
/// own brick comes about one slab of bricks earlier or later. So two slabs of chunks across
/// the largest face of the chunk grid plus the chunks of the bricks in flight, and never more
/// than the level's chunks. 0 for a volume without chunks.
std::uint64_t chunkReuseBytes(const storage::VolumeInfo& level, int brickSize, std::size_t bricksInFlight);

/// How budget bytes are spent on one volume.
struct MemoryPlan {
    FrameMemory frame;                     ///< taken first
    bool resident = false;                 ///< the volume is held in memory as assembled bricks
    std::uint64_t brickCacheBytes = 0;     ///< RenderOptions::brickCacheBytes
    std::vector<std::uint64_t> chunkCache; ///< per level of detail: VolumeSource::setCacheCapacity
    std::uint64_t reuseBytes = 0;          ///< chunkReuseBytes of level 0
};

/// levels[0] is the full-resolution volume, the others a store's coarser levels. Resident
/// when the float32 copy fits half of what the frame leaves, which the bricks may then take;
/// level 0's chunk cache gets up to the other half (it serves the frame that assembles them),
/// else a quarter to three quarters of what the frame leaves; each coarser level up to a
/// quarter of that; no cache more than chunkReuseBytes asks, nor less than 64 MiB where the
/// budget has that much.
/// @throw vx::InputError from checkFrameMemory.
MemoryPlan planMemory(const std::vector<const storage::VolumeInfo*>& levels, const RenderOptions& options, std::uint64_t budget);

/// "1.5 GiB", "640 MiB", "12 KiB", "512 B".
std::string bytesText(std::uint64_t bytes);

} // namespace vx::stages
