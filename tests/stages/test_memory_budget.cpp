#include <doctest/doctest.h>

#include <string>

#include "pipeline/error.hpp"
#include "stages/memory_budget.hpp"

using namespace vx;

namespace {

storage::VolumeInfo chunked(storage::Index3 dims, storage::Index3 chunk)
{
    storage::VolumeInfo info;
    info.dims = dims;
    info.dtype = storage::DType::F32;
    info.chunk = chunk;
    return info;
}

stages::RenderOptions frame(int width, int height)
{
    stages::RenderOptions o;
    o.camera.width = width;
    o.camera.height = height;
    o.slots = 8;
    return o;
}

} // namespace

TEST_CASE("a frame over the memory budget is refused with the largest frame of its shape that fits")
{
    const stages::RenderOptions o = frame(4000, 1000);
    const stages::FrameMemory m = stages::frameMemory(o, 4000, 1000);
    CHECK(m.bytes() == m.bytesPerPixel * 4000000);
    CHECK_NOTHROW(stages::checkFrameMemory(o, 4000, 1000, m.bytes()));
    std::string said;
    try {
        stages::checkFrameMemory(o, 4000, 1000, m.bytes() / 4);
    } catch (const InputError& e) {
        said = e.what();
    }
    // Half of each side fits a quarter of the bytes (floored to whole pixels of the budget).
    CHECK(said.find(": 2000x500 fits") != std::string::npos);
    CHECK(said.find(std::to_string(m.bytesPerPixel) + " bytes a pixel") != std::string::npos);
    const stages::FrameMemory fit = stages::frameMemory(o, 2000, 500);
    CHECK(fit.bytes() <= m.bytes() / 4);
}

TEST_CASE("the chunk reuse window never asks for more than the level's chunks")
{
    // 2 x 2 x 2 chunks of 1 MiB: two slabs plus the bricks in flight would be far more.
    CHECK(stages::chunkReuseBytes(chunked({128, 128, 128}, {64, 64, 64}), 64, 8) == 8ull << 20);
    // 16 x 16 x 16 chunks of 16 KiB, bricks of 32 voxels (with aprons, counted as up to 4
    // chunks an axis): two slabs of 256 chunks and 64 chunks for each of the 8 bricks in flight.
    CHECK(stages::chunkReuseBytes(chunked({256, 256, 256}, {16, 16, 16}), 32, 8) == (2 * 256 + 8 * 64) * 16384ull);
    storage::VolumeInfo contiguous = chunked({64, 64, 64}, {1, 1, 1});
    contiguous.chunk.reset();
    CHECK(stages::chunkReuseBytes(contiguous, 64, 8) == 0);
}

TEST_CASE("the memory plan spends the budget on the frame first, then holds or streams the volume")
{
    const stages::RenderOptions o = frame(100, 100);
    const std::uint64_t framed = stages::frameMemory(o, 100, 100).bytes();
    const storage::VolumeInfo v = chunked({128, 128, 128}, {64, 64, 64}); // 8 MiB as float32
    const std::vector<const storage::VolumeInfo*> levels{&v};
    // Held: the float32 copy fits half of what the frame leaves.
    const stages::MemoryPlan held = stages::planMemory(levels, o, framed + (16ull << 20));
    CHECK(held.resident);
    CHECK(held.brickCacheBytes == 8ull << 20);
    CHECK(held.reuseBytes == 8ull << 20);
    CHECK(held.brickCacheBytes + held.chunkCache[0] <= 16ull << 20);
    // Streamed: the caches stay within what the frame leaves.
    const stages::MemoryPlan streamed = stages::planMemory(levels, o, framed + (8ull << 20));
    CHECK_FALSE(streamed.resident);
    CHECK(streamed.brickCacheBytes == 0);
    CHECK(streamed.chunkCache[0] <= 6ull << 20);
    CHECK_THROWS_AS(stages::planMemory(levels, o, framed - 1), InputError);
}
