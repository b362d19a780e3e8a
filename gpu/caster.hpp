/// @file gpu/caster.hpp
/// @brief The CUDA Map stage as the host sees it: bricks in, fragments (or a composited image)
///        out, with no CUDA type in the interface. Host compilers only (g++ and nvcc, C++17).
///
/// One Caster owns one device: K streams, a brick atlas (3D CUDA arrays sampled through
/// texture objects with hardware trilinear filtering) that doubles as the GPU-resident LRU
/// brick cache, a per-frame device ray table, and, for --reduce-on gpu, the frame's fragment
/// buffer with its counting sort and compositing kernels.
///
/// Life of a batch (one MapReduce item, a run of front-to-back bricks):
///   next()   serial      acquire(key) pins each resident brick (it is not evicted until
///                        the batch completes) and says which bricks need an upload
///   load()   TBB worker  host bricks are assembled and packed into the batch's pinned
///                        staging (BatchResources::staging)
///   submit() TBB worker  upload tables and bricks (cudaMemcpy3DAsync into the atlas), launch
///                        the cast kernel (fragments compacted on the device with cub::BlockScan),
///                        download the counts; returns at once
///   completion thread    waits for the batch's event, downloads exactly the fragments that
///                        exist, calls sink() then done(); no TBB worker ever waits on a stream
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <exception>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "gpu/hd/frame.hpp"
#include "gpu/hd/raycast.hpp"

namespace vx::gpu {

struct CasterConfig {
    int device = 0;
    int streams = 4;                 ///< CUDA streams the batches rotate over
    std::size_t memoryBytes = 0;     ///< device memory this caster may use (0: 80% of free)
    bool reduceOnGpu = false;        ///< keep fragments on the device and composite there
    int maxBrickDims[3] = {65, 65, 65}; ///< largest voxel box of any brick (atlas slot size - 1)
    std::int64_t expectedBricks = 0; ///< distinct bricks a frame may touch (atlas sized for them when it fits)
    int batchSlots = 10;             ///< batches that may be in flight at once (pins per batch are bounded by it)
    /// The frames expected (the renderer's default camera): their per-pixel buffers are made
    /// with the caster, not by the first frame (0: by the first frame; other sizes grow them).
    int frameWidth = 0, frameHeight = 0;
};

/// Per-frame constants (uploaded by beginFrame).
struct FrameSetup {
    /// The frame's constants with host pointers (tf, preint: copied to the device; rays: not
    /// read, the caster makes its own ray table from `rays`).
    hd::FrameParams params{};
    hd::RayGen<float> rays{};
    int technique = 0;                ///< index in hd::Techniques
    const void* techniqueState = nullptr; ///< that technique's value (trivially copyable), read by beginFrame
    std::uint64_t fragmentBound = 0;  ///< at most this many fragments this frame (sum of footprints)
    /// Terminating techniques: batches that upload bricks also bring back the frame's stop
    /// distances (Caster::stopDistances), so that the host leaves bricks behind terminated
    /// rays unread.
    bool occlusionSnapshots = false;
};

/// One brick of a batch: where it lies, where it samples, what it covers on screen.
struct BrickDesc {
    std::int64_t key = 0;            ///< cache key, unique per (level, brick)
    int dims[3] = {0, 0, 0};         ///< voxels of the level held (dataCount)
    hd::BrickBox<float> box{};       ///< owned box, level-0 index space
    hd::Vec3f dataLo{};              ///< data origin in the level's index space
    int level = 0;
    hd::Vec3f scale{1, 1, 1}, offset{0, 0, 0}, levelExtent{}; ///< level-0 index -> level (hd::ScaledView)
    int px0 = 0, py0 = 0, px1 = 0, py1 = 0; ///< footprint, half-open
    float nearT = 0;                 ///< no ray reaches the box before this world distance
    float valueLo = 0, valueHi = 0;  ///< finite values of the data held (bound on the filtered samples' error)
    int cells[3] = {0, 0, 0};        ///< macrocells per axis (0: no empty-space skipping)
    std::int64_t stagingOffset = -1; ///< floats into the batch's staging; -1: resident, no upload
};

/// Resources of one in-flight batch (pinned staging and tables, device tables and output,
/// events), made once per MapReduce slot and reused for every batch that slot carries.
class BatchResources {
public:
    virtual ~BatchResources() = default;
    /// Pinned host memory of at least `floats` floats for packing bricks to upload (grows;
    /// the pointer stays valid until the next call).
    virtual float* staging(std::size_t floats) = 0;
};

struct BatchCallbacks {
    /// Fragments of the batch (the frame technique's Fragment records), in pinned memory
    /// valid for the call only; not called with --reduce-on gpu.
    std::function<void(const void* fragments, std::size_t count)> sink;
    /// Exactly once per submit, last, from the completion thread; error set if the batch failed.
    std::function<void(std::exception_ptr error)> done;
};

struct CasterCounters {
    std::int64_t samples = 0;       ///< since the last beginFrame
    std::int64_t fragments = 0;
    std::uint64_t bytesUploaded = 0;
    std::int64_t bricksUploaded = 0;
    std::int64_t bricksResident = 0; ///< batches' bricks found in the atlas
};

class Caster {
public:
    virtual ~Caster() = default;
    virtual void beginFrame(const FrameSetup& frame) = 0;
    /// Pins the brick if the atlas holds it (true) for the batch being formed; every pinned key
    /// is released when the batch that carries it completes (or by release()).
    virtual bool acquire(std::int64_t key) = 0;
    /// Whether the atlas holds the brick now, without pinning it: a hint (it may be evicted
    /// before a batch acquires it), for reading ahead what will have to be uploaded.
    virtual bool holds(std::int64_t key) = 0;
    /// Unpins keys acquired for a batch that will not be submitted.
    virtual void release(const std::vector<std::int64_t>& keys) = 0;
    /// Largest number of bricks one batch may carry, and of those to upload.
    virtual int maxBricksPerBatch() const = 0;
    virtual int maxUploadsPerBatch() const = 0;
    virtual std::unique_ptr<BatchResources> newBatch() = 0;
    /// Enqueues one batch (bricks whose key was acquire()d must be listed with
    /// stagingOffset -1; every other one is uploaded from staging). Returns at once.
    /// cellFlags holds, brick after brick, cells[0]*cells[1]*cells[2] bytes (1: empty).
    /// @throw vx::gpu::CudaError if enqueueing fails (then callbacks are not called).
    virtual void submit(BatchResources& batch, const std::vector<BrickDesc>& bricks, const std::vector<unsigned char>& cellFlags,
                        BatchCallbacks callbacks) = 0;
    /// --reduce-on gpu, after every batch of the frame completed: the technique's reduce and
    /// stitch of every pixel, premultiplied RGBA, width * height * 4 floats (or the folded
    /// words, one per pixel), in pinned memory
    /// valid until the next frame (the caller copies in parallel). complete is false when the
    /// fragment buffer overflowed: the frame must be rendered again (the buffer has grown to fit).
    struct Reduced {
        bool complete = true;
        const float* rgba = nullptr;
        /// Folding techniques (hd::FoldsOnDevice) instead: each pixel's folded word, for the
        /// host to unfold and stitch (a quarter of the image's bytes to bring back).
        const std::uint32_t* folded = nullptr;
    };
    virtual Reduced finishFrame() = 0;
    /// With FrameSetup::occlusionSnapshots: per pixel (y * width + x), the ray distance at
    /// which some fragment of this frame reached ert (ray entry + u; +inf: none yet; -inf: the
    /// ray misses the volume), as of a completed batch; nullptr until the frame's first such
    /// batch completed. Pinned memory that later batches' copies overwrite while the host
    /// reads it (read each entry with a relaxed atomic load): every value is an upper bound of
    /// this frame's final one, so a brick whose near distance lies behind them all for its
    /// whole footprint would only give fragments the reducer drops.
    virtual float* stopDistances() = 0;
    virtual CasterCounters counters() const = 0;
    virtual std::string describe() const = 0;
};

/// Floats one brick of `dims` voxels takes in staging: one replicated layer past each far
/// face, so the texture unit's neighbour of the last voxel is that voxel again (never a stale
/// texel of another brick, whose NaN would leak through a zero interpolation weight).
inline std::size_t stagingFloats(const int dims[3])
{
    return std::size_t(dims[0] + 1) * std::size_t(dims[1] + 1) * std::size_t(dims[2] + 1);
}

/// Packs a brick (x fastest, strides in elements) into staging with the replicated layer.
inline void packBrick(const float* src, long strideY, long strideZ, const int dims[3], float* dst)
{
    const std::size_t px = std::size_t(dims[0] + 1), py = std::size_t(dims[1] + 1);
    for (int z = 0; z <= dims[2]; ++z) {
        const int sz = z < dims[2] ? z : dims[2] - 1;
        for (int y = 0; y <= dims[1]; ++y) {
            const int sy = y < dims[1] ? y : dims[1] - 1;
            const float* row = src + long(sz) * strideZ + long(sy) * strideY;
            float* out = dst + (std::size_t(z) * py + std::size_t(y)) * px;
            std::memcpy(out, row, std::size_t(dims[0]) * sizeof(float));
            out[dims[0]] = row[dims[0] - 1];
        }
    }
}

/// The replicated layer of a brick already laid out as packBrick() lays it (dims voxels,
/// rows of dims[0] + 1 floats, slices of dims[1] + 1 rows): what packBrick adds past the far faces.
inline void padBrick(const int dims[3], float* dst)
{
    const std::size_t px = std::size_t(dims[0] + 1), py = std::size_t(dims[1] + 1);
    for (int z = 0; z < dims[2]; ++z) {
        float* slice = dst + std::size_t(z) * py * px;
        for (int y = 0; y < dims[1]; ++y) slice[std::size_t(y) * px + std::size_t(dims[0])] = slice[std::size_t(y) * px + std::size_t(dims[0] - 1)];
        std::memcpy(slice + std::size_t(dims[1]) * px, slice + std::size_t(dims[1] - 1) * px, px * sizeof(float));
    }
    std::memcpy(dst + std::size_t(dims[2]) * py * px, dst + std::size_t(dims[2] - 1) * py * px, py * px * sizeof(float));
}

/// @throw vx::Error in a build without CUDA or when the device cannot be used.
std::unique_ptr<Caster> makeCudaCaster(const CasterConfig& config);

} // namespace vx::gpu
