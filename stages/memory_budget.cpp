#include "stages/memory_budget.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <type_traits>
#include <variant>

#include "gpu/hd/raycast.hpp"
#include "pipeline/error.hpp"
#include "stages/technique.hpp"
#include "storage/dtype.hpp"

namespace vx::stages {
namespace {

constexpr std::uint64_t kMiB = std::uint64_t(1) << 20;

} // namespace

std::string bytesText(std::uint64_t bytes)
{
    static constexpr const char* kUnits[] = {"B", "KiB", "MiB", "GiB", "TiB", "PiB"};
    double v = double(bytes);
    int u = 0;
    while (v >= 1024 && u < 5) v /= 1024, ++u;
    char buf[32];
    if (u == 0) std::snprintf(buf, sizeof buf, "%llu B", (unsigned long long)bytes);
    else std::snprintf(buf, sizeof buf, v < 10 ? "%.1f %s" : "%.0f %s", v, kUnits[u]);
    return buf;
}

FrameMemory frameMemory(const RenderOptions& o, int width, int height)
{
    FrameMemory m;
    m.pixels = std::uint64_t(std::max(width, 0)) * std::uint64_t(std::max(height, 0));
    std::visit(
        [&](const auto& tech) {
            using Tech = std::decay_t<decltype(tech)>;
            std::uint64_t b = 4 * sizeof(float);            // the image (ImageRGBA)
            b += sizeof(hd::RaySetup<float>);                // the CPU's ray table
            if (Tech::kTerminates) b += sizeof(float);       // where each ray stopped (opaqueU)
            if (Tech::kTerminates && o.ertPerRay) b += sizeof(std::uint64_t); // the opacity in front (frontT)
            b += sizeof(typename TechniqueReducer<Tech>::Result); // the reduced pixel
            b += sizeof(std::uint64_t);                      // its first fragment in the sorted array
            b += 3;                                          // the PNG's 8-bit RGB
            m.bytesPerPixel = b;
            // Bucketed on arrival (vectors that grow by doubling) and sorted into one array.
            m.bytesPerFragment = 3 * sizeof(typename Tech::Fragment);
        },
        o.technique);
    return m;
}

void checkFrameMemory(const RenderOptions& o, int width, int height, std::uint64_t budget)
{
    const FrameMemory m = frameMemory(o, width, height);
    if (m.bytes() <= budget) return;
    // The largest frame of this shape that fits: both sides scaled alike.
    const double scale = std::sqrt(double(budget / m.bytesPerPixel) / double(m.pixels));
    const int w = std::max(1, int(std::floor(width * scale))), h = std::max(1, int(std::floor(height * scale)));
    const std::uint64_t kGiB = 1024 * kMiB;
    const std::string need = m.bytes() >= kGiB ? std::to_string((m.bytes() + kGiB - 1) / kGiB) + "G"
                                               : std::to_string((m.bytes() + kMiB - 1) / kMiB) + "M";
    throw InputError("--width " + std::to_string(width) + " --height " + std::to_string(height) + ": the frame's image and per-pixel " +
                     "buffers take " + bytesText(m.bytes()) + " (" + std::to_string(m.bytesPerPixel) + " bytes a pixel), over --memory " +
                     bytesText(budget) + ": " + std::to_string(w) + "x" + std::to_string(h) + " fits, or give --memory " + need +
                     " or more");
}

std::uint64_t chunkReuseBytes(const storage::VolumeInfo& info, int brickSize, std::size_t bricksInFlight)
{
    if (!info.chunk) return 0;
    const storage::Index3& c = *info.chunk;
    std::uint64_t g[3], perBrick = 1;
    for (std::size_t a = 0; a < 3; ++a) {
        const std::int64_t edge = std::max<std::int64_t>(c[a], 1);
        g[a] = std::uint64_t((info.dims[a] + edge - 1) / edge);
        // A brick (and its apron voxel) spans this many chunks along the axis, at most.
        perBrick *= std::min<std::uint64_t>(g[a], std::uint64_t((std::max(brickSize, 1) + edge) / edge) + 1);
    }
    const std::uint64_t chunks = g[0] * g[1] * g[2];
    const std::uint64_t face = std::max({g[0] * g[1], g[1] * g[2], g[0] * g[2]});
    const std::uint64_t window = std::min(chunks, 2 * face + std::uint64_t(bricksInFlight) * perBrick);
    return window * std::uint64_t(c[0] * c[1] * c[2]) * storage::dtypeSize(info.dtype);
}

MemoryPlan planMemory(const std::vector<const storage::VolumeInfo*>& levels, const RenderOptions& o, std::uint64_t budget)
{
    MemoryPlan p;
    checkFrameMemory(o, o.camera.width, o.camera.height, budget);
    p.frame = frameMemory(o, o.camera.width, o.camera.height);
    const std::uint64_t rest = budget - p.frame.bytes();
    const storage::VolumeInfo& level0 = *levels.at(0);
    const std::size_t inFlight = bricksInFlight(o, o.backend == RenderOptions::Backend::Cuda);
    p.reuseBytes = chunkReuseBytes(level0, o.brickSize, inFlight);
    p.resident = std::uint64_t(level0.voxelCount()) * sizeof(float) <= rest / 2;
    if (p.resident) p.brickCacheBytes = rest / 2; // bricks assembled once, kept for every frame
    // The chunk caches: room for the reuse window where the budget allows, so that chunks
    // decode once a frame (the first frame, for a resident volume); at least a quarter of the
    // budget (a sixteenth per coarser level) when streaming.
    const std::uint64_t room = p.resident ? rest / 2 : rest * 3 / 4;
    const auto cacheFor = [&](const storage::VolumeInfo& info, std::uint64_t least, std::uint64_t most) {
        const std::uint64_t floor = std::min(64 * kMiB, most); // a few chunks at least, within the budget
        return std::max({least, std::min(chunkReuseBytes(info, o.brickSize, inFlight), most), floor});
    };
    p.chunkCache.push_back(cacheFor(level0, p.resident ? 0 : rest / 4, room));
    for (std::size_t k = 1; k < levels.size(); ++k)
        p.chunkCache.push_back(cacheFor(*levels[k], p.resident ? 0 : rest / 16, room / 4));
    return p;
}

} // namespace vx::stages
