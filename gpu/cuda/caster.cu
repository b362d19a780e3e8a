// The CUDA Map stage (gpu/caster.hpp): brick atlas + LRU residency, batched cast kernels with
// on-device compaction, a completion thread, and the optional on-device reduce.
//
// Every CUDA call goes through VX_CUDA_CHECK (throws vx::gpu::CudaError with call, file and
// line), every launch is followed by VX_CUDA_CHECK_LAUNCH; destructors use VX_CUDA_WARN.
#include <algorithm>
#include <atomic>
#include <cfloat>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <list>
#include <mutex>
#include <thread>
#include <unordered_map>

#include <cub/block/block_reduce.cuh>
#include <cub/block/block_scan.cuh>
#include <cub/device/device_scan.cuh>
#include <nvtx3/nvToolsExt.h>

#include "gpu/caster.hpp"
#include "gpu/hd/techniques.hpp"
#include "gpu/cuda/buffers.hpp"
#include "gpu/cuda/check.hpp"
#include "gpu/cuda/texture.hpp"
#include "pipeline/sort_within_key.hpp"
#include "pipeline/trace.hpp"

namespace vx::gpu {
namespace {

namespace trace = pipeline::trace;

constexpr int kTileW = 16, kTileH = 8, kTileThreads = kTileW * kTileH;
constexpr int kMaxAtlases = 48;

struct NvtxRange {
    explicit NvtxRange(const char* name) noexcept { nvtxRangePushA(name); }
    ~NvtxRange() { nvtxRangePop(); }
};

// Every pipeline span (read, decode, assemble, submit, partition, sort, reduce, ...) is also an
// NVTX range in CUDA builds, for Nsight Systems; NVTX costs a branch when no tool listens.
void nvtxPush(const char* name) { nvtxRangePushA(name); }
void nvtxPop() { nvtxRangePop(); }
const bool kNvtxHooked = (trace::setRangeHooks(nvtxPush, nvtxPop), true);

// ---- what the kernels read: flat, pointer-free except device addresses ----

struct DevBrick {
    hd::BrickBox<float> box;
    hd::Vec3f texOrigin; ///< atlas slot origin + 0.5 (texel centres)
    hd::Vec3f dataLo;
    hd::Vec3f scale, offset, levelExtent;
    int nx, ny, nz;    ///< voxels held in the slot
    float filterError; ///< TexSampler::error()
    int level, atlas;
    int px1, py1;
    float nearT;
    int cellsAt; ///< byte offset of the macrocell flags in the batch table, -1: none
    int mx, my, mz;
};

struct Tile {
    int brick, x0, y0;
};

struct Atlases {
    cudaTextureObject_t tex[kMaxAtlases];
};

/// The frame's constants with device pointers (rays, tf, preint), and the per-pixel stop offsets.
struct FrameConst : hd::FrameParams {
    unsigned* opaqueU; ///< float bits per pixel: u where a fragment reached ert (non-negative: int order)
};

struct Output {
    void* fragments;
    unsigned long long* count; ///< [0] appended (may pass capacity: overflow), [1] samples
    unsigned long long capacity;
    unsigned* pixelCounts; ///< reduce on GPU: fragments per pixel, or (folding techniques) the pixel's folded word
};

/// Trilinear sample through the texture unit. Its interpolation weights have 8 fractional
/// bits, taken from the texel coordinate, whose rounding would depend on where the brick sits
/// in the atlas: the brick-local position (exact: p minus an integer) is snapped to 1/256 of a
/// voxel first, so the sum with the slot origin is exact and every brick, slot and frame gets
/// the same weights, hence the same sample (brick invariance, skipping, eviction: bit for bit).
/// The snap moves a sample by at most 1/512 voxel, the unit's own resolution, so a filtered
/// sample is the exact interpolant a 1/512 voxel away along each axis: within error() of it
/// (three axes, each changing the interpolant by at most the brick's value range a voxel).
/// exact() is hd::BrickView's arithmetic on the eight voxels, fetched at texel centres (where
/// the weights are exactly 0 and 1): for techniques whose result turns on a comparison
/// (isosurfaces) near where the filtered sample cannot decide it.
struct TexSampler {
    cudaTextureObject_t tex;
    hd::Vec3f lo, origin;
    int nx, ny, nz;
    float err;
    __device__ __forceinline__ static float snap(float v) { return rintf(v * 256.0f) * (1.0f / 256.0f); }
    __device__ __forceinline__ float voxel() const { return 1.0f; }
    __device__ __forceinline__ float error() const { return err; }
    __device__ __forceinline__ float operator()(const hd::Vec3<float>& p) const
    {
        return tex3D<float>(tex, snap(p.x - lo.x) + origin.x, snap(p.y - lo.y) + origin.y, snap(p.z - lo.z) + origin.z);
    }
    __device__ __forceinline__ float exact(const hd::Vec3<float>& p) const
    {
        const float x = p.x - lo.x, y = p.y - lo.y, z = p.z - lo.z;
        const int mx = nx > 1 ? nx - 2 : 0, my = ny > 1 ? ny - 2 : 0, mz = nz > 1 ? nz - 2 : 0;
        const int ix = min(max(int(floorf(x)), 0), mx), iy = min(max(int(floorf(y)), 0), my), iz = min(max(int(floorf(z)), 0), mz);
        const float fx = x - float(ix), fy = y - float(iy), fz = z - float(iz);
        const float x0 = origin.x + float(ix), y0 = origin.y + float(iy), z0 = origin.z + float(iz);
        const float x1 = x0 + (nx > 1 ? 1.0f : 0.0f), y1 = y0 + (ny > 1 ? 1.0f : 0.0f), z1 = z0 + (nz > 1 ? 1.0f : 0.0f);
        const auto at = [&](float tx, float ty, float tz) { return tex3D<float>(tex, tx, ty, tz); };
        const float v[8] = {at(x0, y0, z0), at(x1, y0, z0), at(x0, y1, z0), at(x1, y1, z0),
                            at(x0, y0, z1), at(x1, y0, z1), at(x0, y1, z1), at(x1, y1, z1)};
        return hd::trilinear(v, fx, fy, fz);
    }
};

/// A coarser level sampled at level-0 positions (hd::ScaledView's mapping).
struct TexScaledSampler {
    TexSampler s;
    hd::Vec3f scale, offset, extent;
    __device__ __forceinline__ float voxel() const { return 1.0f / scale.x; }
    __device__ __forceinline__ float error() const { return s.error(); }
    __device__ __forceinline__ hd::Vec3<float> level(const hd::Vec3<float>& p) const
    {
        return {hd::clampv(p.x * scale.x + offset.x, 0.0f, extent.x), hd::clampv(p.y * scale.y + offset.y, 0.0f, extent.y),
                hd::clampv(p.z * scale.z + offset.z, 0.0f, extent.z)};
    }
    __device__ __forceinline__ float operator()(const hd::Vec3<float>& p) const { return s(level(p)); }
    __device__ __forceinline__ float exact(const hd::Vec3<float>& p) const { return s.exact(level(p)); }
};

/// Appends the block's valid records at one atomically reserved offset (cub::BlockScan), and
/// adds the block's sample count. Called by every thread of the block.
template <class Record>
__device__ __forceinline__ void compactAppend(bool valid, const Record& rec, long taken, const Output& out, unsigned* pixelCount)
{
    using Scan = cub::BlockScan<int, kTileThreads>;
    using Reduce = cub::BlockReduce<unsigned long long, kTileThreads>;
    __shared__ union {
        typename Scan::TempStorage scan;
        typename Reduce::TempStorage reduce;
    } tmp;
    __shared__ unsigned long long base;
    int index, total;
    Scan(tmp.scan).ExclusiveSum(valid ? 1 : 0, index, total);
    __syncthreads();
    const unsigned long long blockTaken = Reduce(tmp.reduce).Sum((unsigned long long)taken);
    if (threadIdx.x == 0) {
        base = total ? atomicAdd(out.count, (unsigned long long)total) : 0ull;
        if (blockTaken) atomicAdd(out.count + 1, blockTaken);
    }
    __syncthreads();
    if (!valid) return;
    const unsigned long long at = base + (unsigned long long)index;
    if (at >= out.capacity) return; // overflow: the host sees count > capacity and redoes the frame
    static_cast<Record*>(out.fragments)[at] = rec;
    if (pixelCount) atomicAdd(pixelCount, 1u);
}

__global__ void makeRays(hd::RayGen<float> gen, hd::VolumeFrame<float> vf, hd::RaySetup<float>* rays, unsigned* opaqueU)
{
    const int pixels = gen.width * gen.height;
    const int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= pixels) return;
    hd::Vec3f o, d;
    gen.ray(i % gen.width, i / gen.width, o, d);
    hd::RaySetup<float> r;
    hd::setupRay(o, d, vf, r);
    rays[i] = r;
    opaqueU[i] = __float_as_uint(INFINITY);
}

/// Caster::stopDistances: where each pixel's ray stopped (ray entry + u), for the host.
__global__ void snapshotStops(const hd::RaySetup<float>* rays, const unsigned* opaqueU, int pixels, float* stops)
{
    const int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= pixels) return;
    const hd::RaySetup<float> r = rays[i];
    // (the same float sum as castBricks' depth test, so the host's test implies the kernel's)
    stops[i] = r.length > 0.0f ? r.tEnter + __uint_as_float(__ldcg(opaqueU + i)) : -INFINITY;
}

/// One technique's cast of a batch: a thread per (brick, pixel) of the batch's tiles runs the
/// technique's hd cast (hd::brickSpan, hd::castSpan), as the CPU's mappers do per pixel.
template <class Tech, bool kReduceOnGpu>
__global__ void __launch_bounds__(kTileThreads) castBricks(FrameConst f, Tech tech, const DevBrick* bricks, const Tile* tiles,
                                                             const unsigned char* cellFlags, Atlases atlases, Output out)
{
    const Tile tile = tiles[blockIdx.x];
    const DevBrick b = bricks[tile.brick];
    const int x = tile.x0 + int(threadIdx.x) % kTileW, y = tile.y0 + int(threadIdx.x) / kTileW;
    typename Tech::Fragment frag[Tech::kMaxFragments] = {};
    int made = 0;
    long taken = 0;
    if (x < b.px1 && y < b.py1) {
        const unsigned key = unsigned(y) * unsigned(f.width) + unsigned(x);
        const hd::RaySetup<float> ray = f.rays[key];
        // Half a step of margin keeps the cheap depth test conservative (as on the CPU).
        const float nearT = b.nearT - 0.5f * f.grid.dt;
        const float opaque = Tech::kTerminates ? __uint_as_float(__ldcg(f.opaqueU + key)) : INFINITY;
        hd::RaySpan<float> span;
        if (hd::brickSpan<Tech>(f, ray, x, y, b.box, nearT, opaque, span)) {
            const hd::MacroCells cells{b.cellsAt >= 0 ? cellFlags + b.cellsAt : nullptr, b.mx, b.my, b.mz, f.macroCell,
                                       b.dataLo, b.scale, b.offset};
            const TexSampler tex{atlases.tex[b.atlas], b.dataLo, b.texOrigin, b.nx, b.ny, b.nz, b.filterError};
            float stopU;
            made = b.level == 0 ? hd::castSpan(tech, f, ray, span, key, tex, &cells, frag, stopU, taken)
                                : hd::castSpan(tech, f, ray, span, key, TexScaledSampler{tex, b.scale, b.offset, b.levelExtent}, &cells,
                                               frag, stopU, taken);
            if constexpr (Tech::kTerminates) {
                if (stopU < opaque) atomicMin(f.opaqueU + key, __float_as_uint(stopU));
            }
        }
    }
    // (every thread of the block appends kMaxFragments times: compactAppend is a block-wide scan)
    for (int k = 0; k < Tech::kMaxFragments; ++k) {
        const bool valid = k < made;
        if constexpr (kReduceOnGpu && hd::FoldsOnDevice<Tech>::value) {
            // (capacity 0: counted, not stored)
            if (valid) atomicMax(out.pixelCounts + frag[k].key, Tech::foldKey(frag[k]));
            compactAppend(valid, frag[k], k == 0 ? taken : 0, out, nullptr);
        } else {
            compactAppend(valid, frag[k], k == 0 ? taken : 0, out, kReduceOnGpu && valid ? out.pixelCounts + frag[k].key : nullptr);
        }
    }
}

/// The counting sort's scatter: each fragment to its pixel's run (offsets from the scan).
template <class Fragment>
__global__ void scatterFragments(const Fragment* in, unsigned n, const unsigned* offsets, unsigned* cursor, Fragment* out)
{
    const unsigned i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    const Fragment f = in[i];
    out[offsets[f.key] + atomicAdd(cursor + f.key, 1u)] = f;
}

/// One pixel: its fragments ordered (ordered techniques) and reduced, then stitched, with the
/// same hd code as the host's reducer and stitch.
template <class Tech>
__global__ void reducePixels(Tech tech, hd::TfTable tf, typename Tech::Fragment* sorted, const unsigned* offsets, const unsigned* counts,
                             unsigned pixels, float4* rgba)
{
    using Fragment = typename Tech::Fragment;
    const unsigned k = blockIdx.x * blockDim.x + threadIdx.x;
    if (k >= pixels) return;
    Fragment* seg = sorted + offsets[k];
    const unsigned n = counts[k];
    if constexpr (Tech::kOrdered) pipeline::sortWithinKey(seg, n, [](const Fragment& a, const Fragment& b) { return Tech::before(a, b); });
    const typename Tech::template Pixel<float> p = n ? tech.reduce(seg, n) : typename Tech::template Pixel<float>{};
    float c[4];
    tech.stitch(p, tf, c);
    rgba[k] = make_float4(c[0], c[1], c[2], c[3]);
}

/// Calls f(technique) with the technique at `index` of hd::Techniques, its value copied from state.
template <class F, class... T>
void dispatch(hd::TechniqueList<T...>, int index, const void* state, F&& f)
{
    int i = 0;
    const auto load = [&](auto tag) {
        decltype(tag) tech;
        std::memcpy(static_cast<void*>(&tech), state, sizeof tech);
        f(tech);
        return true;
    };
    const bool found = ((i++ == index ? load(T{}) : false) || ...);
    VX_CHECK(found);
}

/// Loads every kernel of every technique (the module loads lazily at first launch otherwise).
template <class... T>
void loadKernels(hd::TechniqueList<T...>)
{
    cudaFuncAttributes attributes{};
    const auto one = [&](auto tag) {
        using Tech = decltype(tag);
        VX_CUDA_CHECK(cudaFuncGetAttributes(&attributes, castBricks<Tech, true>));
        VX_CUDA_CHECK(cudaFuncGetAttributes(&attributes, castBricks<Tech, false>));
        VX_CUDA_CHECK(cudaFuncGetAttributes(&attributes, scatterFragments<typename Tech::Fragment>));
        VX_CUDA_CHECK(cudaFuncGetAttributes(&attributes, reducePixels<Tech>));
    };
    (one(T{}), ...);
}

template <class T>
std::size_t alignUp(std::size_t n)
{
    return (n + alignof(T) - 1) / alignof(T) * alignof(T);
}

int ceilDiv(int a, int b) { return (a + b - 1) / b; }

// ---- the atlas: 3D arrays cut into brick slots, also the GPU-resident LRU brick cache ----

class Atlas {
public:
    struct Slot {
        int atlas = 0, x = 0, y = 0, z = 0; ///< texel origin
        std::int64_t key = -1;
        int pins = 0;
        std::list<int>::iterator lru;
        bool inLru = false;
    };

    /// Allocates `slots` slots of `dims` texels (all at once: cudaMalloc3DArray synchronizes).
    void allocate(const int dims[3], std::size_t slots)
    {
        for (int a = 0; a < 3; ++a) m_dims[a] = dims[a];
        const std::size_t slotBytes = std::size_t(dims[0]) * std::size_t(dims[1]) * std::size_t(dims[2]) * sizeof(float);
        // At most 2 GiB and 2048 texels per axis an array; kMaxAtlases arrays.
        const std::size_t perArray = std::max<std::size_t>(1, std::min<std::size_t>((std::size_t(2) << 30) / slotBytes, 4096));
        std::size_t left = std::min(slots, perArray * kMaxAtlases);
        const cudaChannelFormatDesc format = cudaCreateChannelDesc<float>();
        while (left > 0) {
            const std::size_t n = std::min(left, perArray);
            int g = std::max(1, int(std::ceil(std::cbrt(double(n)))));
            const int maxPerAxis = std::max(1, 2048 / std::max({dims[0], dims[1], dims[2]}));
            g = std::min(g, maxPerAxis);
            const int gz = std::min(maxPerAxis, ceilDiv(int(n), g * g));
            cudaArray_t array = nullptr;
            VX_CUDA_CHECK(cudaMalloc3DArray(&array, &format, make_cudaExtent(std::size_t(g * dims[0]), std::size_t(g * dims[1]), std::size_t(gz * dims[2]))));
            const cudaTextureObject_t tex = linearTexture(array);
            const int index = int(m_arrays.size());
            m_arrays.push_back(array);
            m_textures.push_back(tex);
            std::size_t made = 0;
            for (int z = 0; z < gz && made < n; ++z)
                for (int y = 0; y < g && made < n; ++y)
                    for (int x = 0; x < g && made < n; ++x, ++made) {
                        Slot s;
                        s.atlas = index;
                        s.x = x * dims[0], s.y = y * dims[1], s.z = z * dims[2];
                        m_slots.push_back(s);
                    }
            m_bytes += std::size_t(g * dims[0]) * std::size_t(g * dims[1]) * std::size_t(gz * dims[2]) * sizeof(float);
            left -= made;
        }
        for (int i = 0; i < int(m_slots.size()); ++i) {
            m_slots[std::size_t(i)].lru = m_lru.insert(m_lru.end(), i);
            m_slots[std::size_t(i)].inLru = true;
        }
    }

    ~Atlas()
    {
        for (cudaTextureObject_t t : m_textures) VX_CUDA_WARN(cudaDestroyTextureObject(t));
        for (cudaArray_t a : m_arrays) VX_CUDA_WARN(cudaFreeArray(a));
    }

    /// Pins key's slot if resident; returns the slot or -1.
    int acquire(std::int64_t key)
    {
        std::lock_guard lock(m_mutex);
        const auto it = m_byKey.find(key);
        if (it == m_byKey.end()) return -1;
        pin(it->second);
        return it->second;
    }
    int find(std::int64_t key)
    {
        std::lock_guard lock(m_mutex);
        const auto it = m_byKey.find(key);
        return it == m_byKey.end() ? -1 : it->second;
    }
    /// A pinned slot for key, evicting the least recently used unpinned brick.
    /// @throw vx::Error when every slot is pinned (cannot happen while pins per batch are
    ///        bounded by slots / batches in flight, which the caster guarantees).
    int insert(std::int64_t key)
    {
        std::lock_guard lock(m_mutex);
        if (m_lru.empty()) throw Error("GPU brick atlas: every slot is in use (raise --gpu-memory)");
        const int i = m_lru.front();
        Slot& s = m_slots[std::size_t(i)];
        if (s.key >= 0) m_byKey.erase(s.key);
        s.key = key;
        m_byKey[key] = i;
        pin(i);
        return i;
    }
    void release(int i)
    {
        std::lock_guard lock(m_mutex);
        Slot& s = m_slots[std::size_t(i)];
        VX_CHECK(s.pins > 0);
        if (--s.pins == 0) {
            s.lru = m_lru.insert(m_lru.end(), i);
            s.inLru = true;
        }
    }
    /// A slot whose upload failed holds nothing.
    void forget(int i)
    {
        std::lock_guard lock(m_mutex);
        Slot& s = m_slots[std::size_t(i)];
        if (s.key >= 0) m_byKey.erase(s.key);
        s.key = -1;
    }
    void releaseKey(std::int64_t key)
    {
        int i;
        {
            std::lock_guard lock(m_mutex);
            const auto it = m_byKey.find(key);
            VX_CHECK(it != m_byKey.end());
            i = it->second;
        }
        release(i);
    }
    const Slot& slot(int i) const { return m_slots[std::size_t(i)]; }
    cudaArray_t array(int a) const { return m_arrays[std::size_t(a)]; }
    Atlases textures() const
    {
        Atlases t{};
        for (std::size_t i = 0; i < m_textures.size(); ++i) t.tex[i] = m_textures[i];
        return t;
    }
    std::size_t slots() const noexcept { return m_slots.size(); }
    std::size_t bytes() const noexcept { return m_bytes; }
    const int* dims() const noexcept { return m_dims; }

private:
    void pin(int i)
    {
        Slot& s = m_slots[std::size_t(i)];
        if (s.pins++ == 0 && s.inLru) {
            m_lru.erase(s.lru);
            s.inLru = false;
        }
    }
    std::mutex m_mutex;
    std::vector<cudaArray_t> m_arrays;
    std::vector<cudaTextureObject_t> m_textures;
    std::vector<Slot> m_slots;
    std::list<int> m_lru; ///< unpinned slots, least recently used first
    std::unordered_map<std::int64_t, int> m_byKey;
    std::size_t m_bytes = 0;
    int m_dims[3] = {0, 0, 0};
};

class Event {
public:
    Event() { VX_CUDA_CHECK(cudaEventCreate(&m_event)); }
    ~Event() { VX_CUDA_WARN(cudaEventDestroy(m_event)); }
    Event(const Event&) = delete;
    Event& operator=(const Event&) = delete;
    cudaEvent_t get() const noexcept { return m_event; }

private:
    cudaEvent_t m_event = nullptr;
};

class CudaBatch final : public BatchResources {
public:
    explicit CudaBatch(int streamIndex) : stream(streamIndex) {}
    float* staging(std::size_t floats) override
    {
        stagingHost.reserve(std::max<std::size_t>(floats, 1));
        return stagingHost.data();
    }

    int stream;
    PinnedBuffer<float> stagingHost;
    PinnedBuffer<unsigned char> tableHost;
    DeviceBuffer<unsigned char> tableDevice;
    DeviceBuffer<unsigned char> fragmentsDevice;
    PinnedBuffer<unsigned char> fragmentsHost;
    DeviceBuffer<unsigned long long> countersDevice{2};
    PinnedBuffer<unsigned long long> countersHost{2};
    Event start, uploaded, cast, done, copied;
    // the batch in flight
    std::vector<int> slotsUsed;
    std::vector<int> slotsUploaded;
    BatchCallbacks callbacks;
    std::uint64_t uploadBytes = 0;
    std::int64_t uploads = 0;
    std::int64_t id = 0;
    bool snapshot = false; ///< brings back the stop distances (Caster::stopDistances)
};

class CudaCaster final : public Caster {
public:
    explicit CudaCaster(const CasterConfig& config) : m_config(config)
    {
        int count = 0;
        VX_CUDA_CHECK(cudaGetDeviceCount(&count));
        if (config.device < 0 || config.device >= count)
            throw Error("CUDA device " + std::to_string(config.device) + " does not exist (" + std::to_string(count) + " visible)");
        VX_CUDA_CHECK(cudaSetDevice(config.device));
        cudaDeviceProp prop{};
        VX_CUDA_CHECK(cudaGetDeviceProperties(&prop, config.device));
        m_name = prop.name;
        std::size_t freeBytes = 0, totalBytes = 0;
        VX_CUDA_CHECK(cudaMemGetInfo(&freeBytes, &totalBytes));
        m_budget = config.memoryBytes ? config.memoryBytes : std::size_t(double(freeBytes) * 0.8);
        if (m_budget > freeBytes)
            throw Error("--gpu-memory " + std::to_string(m_budget >> 20) + " MiB exceeds the device's free " +
                        std::to_string(freeBytes >> 20) + " MiB");
        const int streams = std::max(1, config.streams);
        for (int i = 0; i < streams; ++i) {
            cudaStream_t s = nullptr;
            VX_CUDA_CHECK(cudaStreamCreateWithFlags(&s, cudaStreamNonBlocking));
            m_streams.push_back(s);
            m_streamTracks.push_back(trace::namedTrack("cuda stream " + std::to_string(i)));
        }
        int slotDims[3];
        for (int a = 0; a < 3; ++a) slotDims[a] = std::max(1, config.maxBrickDims[a]) + 1; // + the replicated pad layer
        const std::size_t slotBytes = std::size_t(slotDims[0]) * std::size_t(slotDims[1]) * std::size_t(slotDims[2]) * sizeof(float);
        // Three quarters of the budget for bricks; the rest holds rays, tables and fragments.
        const std::size_t most = m_budget / 4 * 3 / slotBytes;
        const std::size_t inFlight = std::size_t(config.batchSlots + 2);
        const std::size_t want = std::size_t(std::max<std::int64_t>(config.expectedBricks, 0)) + inFlight * 32;
        const std::size_t slots = std::min(most, want);
        if (slots < inFlight)
            throw InputError("--gpu-memory " + std::to_string(m_budget >> 20) + " MiB holds " + std::to_string(slots) +
                             " bricks of " + std::to_string(slotBytes >> 10) + " KiB; at least " + std::to_string(inFlight) +
                             " are needed (smaller --brick or more memory)");
        m_atlas.allocate(slotDims, slots);
        m_frameStart = std::make_unique<Event>();
        // Pins held by batches in flight never exceed the slots: a free slot always exists.
        m_maxBricks = int(std::min<std::size_t>(256, m_atlas.slots() / inFlight));
        // Uploads per batch: about 32 MiB of bricks (26 of 64^3, 3 of 128^3). A batch is cast
        // once all of its bricks are assembled, and bricks are culled against the stop
        // distances of the batches before it: 32 bricks of 128^3 (280 MiB) kept the GPU idle
        // for the first half second of a 1024^3 first frame and read bricks that smaller
        // batches would have found hidden.
        const std::size_t uploadBricks = std::max<std::size_t>(1, (std::size_t(32) << 20) / slotBytes);
        m_maxUploads = int(std::min<std::size_t>({std::size_t(m_maxBricks), 32, uploadBricks}));
        warmUp(slotBytes);
        m_completion = std::thread([this] { completionLoop(); });
    }

    /// Ready before the first frame: kernels load lazily at their first launch, and
    /// cudaMallocHost / cudaMalloc synchronize the device. A first frame that met them would
    /// hold every batch behind the first one while no brick is read; here they count as set-up.
    void warmUp(std::size_t slotBytes)
    {
        cudaFuncAttributes attributes{};
        VX_CUDA_CHECK(cudaFuncGetAttributes(&attributes, makeRays));
        VX_CUDA_CHECK(cudaFuncGetAttributes(&attributes, snapshotStops));
        loadKernels(hd::Techniques{});
        // One batch per pipeline slot, with staging for its most uploads and room for tables.
        const std::size_t stagingFloats = std::size_t(m_maxUploads) * (slotBytes / sizeof(float));
        constexpr std::size_t kTableBytes = std::size_t(64) << 10;
        for (int i = 0; i < m_config.batchSlots; ++i) {
            auto batch = std::make_unique<CudaBatch>(m_nextStream.fetch_add(1) % int(m_streams.size()));
            batch->stagingHost.reset(stagingFloats);
            batch->tableHost.reset(kTableBytes);
            batch->tableDevice.reset(kTableBytes);
            m_readyBatches.push_back(std::move(batch));
        }
        // The per-pixel buffers beginFrame and finishFrame would otherwise make (and the first
        // frame wait for) in the first frame.
        const std::size_t pixels = std::size_t(std::max(0, m_config.frameWidth)) * std::size_t(std::max(0, m_config.frameHeight));
        if (pixels == 0) return;
        m_rays.reserve(pixels);
        m_opaque.reserve(pixels);
        m_frameCounters.reserve(2);
        m_frameCountersHost.reserve(2);
        m_stops.reserve(pixels);
        m_stopsHost.reserve(pixels);
        if (m_config.reduceOnGpu) {
            m_pixelCounts.reserve(pixels);
            m_pixelOffsets.reserve(pixels);
            m_cursor.reserve(pixels);
            m_image.reserve(pixels);
            m_imageHost.reserve(pixels);
            m_foldedHost.reserve(pixels);
            std::size_t tempBytes = 0;
            VX_CUDA_CHECK(cub::DeviceScan::ExclusiveSum(nullptr, tempBytes, m_pixelCounts.data(), m_pixelOffsets.data(), int(pixels), m_streams[0]));
            m_scanTemp.reserve(tempBytes);
        }
    }

    ~CudaCaster() override
    {
        {
            std::lock_guard lock(m_queueMutex);
            m_stop = true;
        }
        m_queueCv.notify_all();
        if (m_completion.joinable()) m_completion.join();
        VX_CUDA_WARN(cudaDeviceSynchronize());
        for (cudaStream_t s : m_streams) VX_CUDA_WARN(cudaStreamDestroy(s));
    }

    std::string describe() const override
    {
        return "cuda device " + std::to_string(m_config.device) + " (" + m_name + "), " + std::to_string(m_streams.size()) +
               " streams, atlas " + std::to_string(m_atlas.slots()) + " bricks (" + std::to_string(m_atlas.bytes() >> 20) +
               " MiB), budget " + std::to_string(m_budget >> 20) + " MiB, reduce on " + (m_config.reduceOnGpu ? "gpu" : "cpu");
    }

    int maxBricksPerBatch() const override { return m_maxBricks; }
    int maxUploadsPerBatch() const override { return m_maxUploads; }

    bool acquire(std::int64_t key) override { return m_atlas.acquire(key) >= 0; }
    bool holds(std::int64_t key) override { return m_atlas.find(key) >= 0; }
    void release(const std::vector<std::int64_t>& keys) override
    {
        for (std::int64_t k : keys) m_atlas.releaseKey(k);
    }

    std::unique_ptr<BatchResources> newBatch() override
    {
        VX_CUDA_CHECK(cudaSetDevice(m_config.device));
        {
            std::lock_guard lock(m_readyMutex);
            if (!m_readyBatches.empty()) {
                std::unique_ptr<BatchResources> batch = std::move(m_readyBatches.back());
                m_readyBatches.pop_back();
                return batch;
            }
        }
        return std::make_unique<CudaBatch>(m_nextStream.fetch_add(1) % int(m_streams.size()));
    }

    void beginFrame(const FrameSetup& frame) override
    {
        NvtxRange nvtx("beginFrame");
        VX_CUDA_CHECK(cudaSetDevice(m_config.device));
        rethrowPending();
        m_frame = frame;
        m_frame.techniqueState = nullptr; // (the caller's; copied below)
        dispatch(hd::Techniques{}, frame.technique, frame.techniqueState, [&](const auto& tech) {
            m_fragmentBytes = sizeof(typename std::decay_t<decltype(tech)>::Fragment);
            m_folds = hd::FoldsOnDevice<std::decay_t<decltype(tech)>>::value;
            m_techniqueState.resize(sizeof tech);
            std::memcpy(m_techniqueState.data(), static_cast<const void*>(&tech), sizeof tech);
        });
        const hd::FrameParams& params = frame.params;
        const int W = frame.rays.width, H = frame.rays.height;
        const std::size_t pixels = std::size_t(W) * std::size_t(H);
        m_rays.reserve(pixels);
        m_opaque.reserve(pixels);
        m_tfStep.reserve(std::size_t(params.tf.size) * 4);
        m_tfUnit.reserve(std::size_t(params.tf.size));
        m_frameCounters.reserve(2);
        m_frameCountersHost.reserve(2);
        cudaStream_t s = m_streams[0];
        VX_CUDA_CHECK(cudaMemcpyAsync(m_tfStep.data(), params.tf.rgbaStep, std::size_t(params.tf.size) * 4 * sizeof(float), cudaMemcpyHostToDevice, s));
        VX_CUDA_CHECK(cudaMemcpyAsync(m_tfUnit.data(), params.tf.alphaUnit, std::size_t(params.tf.size) * sizeof(float), cudaMemcpyHostToDevice, s));
        VX_CUDA_CHECK(cudaMemsetAsync(m_frameCounters.data(), 0, 2 * sizeof(unsigned long long), s));
        if (params.preint.rgba && (params.preint.rgba != m_preintSource || m_preint.size() < std::size_t(params.preint.size) * params.preint.size * 4)) {
            // The renderer's table, fixed for its lifetime: uploaded once.
            const std::size_t floats = std::size_t(params.preint.size) * std::size_t(params.preint.size) * 4;
            m_preint.reserve(floats);
            VX_CUDA_CHECK(cudaMemcpyAsync(m_preint.data(), params.preint.rgba, floats * sizeof(float), cudaMemcpyHostToDevice, s));
            m_preintSource = params.preint.rgba;
        }
        if (m_config.reduceOnGpu) {
            // Upper bound (footprints) unless it would crowd out the atlas; an overflow grows
            // the buffers and the frame is rendered again.
            const std::size_t room = (m_budget > m_atlas.bytes() ? m_budget - m_atlas.bytes() : 0) / (3 * m_fragmentBytes);
            std::size_t want = std::min<std::size_t>(frame.fragmentBound, std::max<std::size_t>(room, 1 << 20));
            want = std::max<std::size_t>({want, m_fragmentsNeeded, 1024});
            want = std::min<std::size_t>(want, 0xF0000000u); // offsets are 32-bit
            if (!m_folds) { // (folding techniques store no fragment)
                m_frameFragments.reserve(want * m_fragmentBytes);
                m_sortedFragments.reserve(want * m_fragmentBytes);
                m_fragmentCapacity = m_frameFragments.bytes() / m_fragmentBytes;
            }
            m_pixelCounts.reserve(pixels);
            m_pixelOffsets.reserve(pixels);
            m_cursor.reserve(pixels);
            VX_CUDA_CHECK(cudaMemsetAsync(m_pixelCounts.data(), 0, pixels * sizeof(unsigned), s));
        }
        m_stopsValid.store(false);
        if (frame.occlusionSnapshots) {
            m_stops.reserve(pixels);
            m_stopsHost.reserve(pixels);
        }
        makeRays<<<unsigned(ceilDiv(int(pixels), 256)), 256, 0, s>>>(frame.rays, params.volume, m_rays.data(), m_opaque.data());
        VX_CUDA_CHECK_LAUNCH("makeRays");
        VX_CUDA_CHECK(cudaEventRecord(m_frameStart->get(), s));
        VX_CUDA_CHECK(cudaStreamSynchronize(s)); // main thread, between frames: batches start after this
        m_frameStartNs = trace::nowNs();
        m_samples = 0;
        m_fragments = 0;
        m_bytesUploaded = 0;
        m_bricksUploaded = 0;
        m_bricksResident = 0;
    }

    void submit(BatchResources& resources, const std::vector<BrickDesc>& bricks, const std::vector<unsigned char>& cellFlags,
                BatchCallbacks callbacks) override
    {
        NvtxRange nvtx("submit");
        CudaBatch& batch = static_cast<CudaBatch&>(resources);
        std::size_t processed = 0; // bricks whose pin moved into batch.slotsUsed
        batch.slotsUsed.clear();
        batch.slotsUploaded.clear();
        try {
            VX_CUDA_CHECK(cudaSetDevice(m_config.device));
            cudaStream_t s = m_streams[std::size_t(batch.stream)];
            const std::uint64_t tStart = trace::enabled() ? trace::nowNs() : 0;
            // Tables: bricks, tiles, macrocell flags, one upload.
            std::size_t tiles = 0, footprint = 0;
            for (const BrickDesc& d : bricks) {
                tiles += std::size_t(ceilDiv(d.px1 - d.px0, kTileW)) * std::size_t(ceilDiv(d.py1 - d.py0, kTileH));
                footprint += std::size_t(d.px1 - d.px0) * std::size_t(d.py1 - d.py0);
            }
            const std::size_t brickBytes = alignUp<Tile>(bricks.size() * sizeof(DevBrick));
            const std::size_t tileBytes = alignUp<DevBrick>(tiles * sizeof(Tile));
            const std::size_t tableBytes = brickBytes + tileBytes + cellFlags.size();
            batch.tableHost.reserve(tableBytes);
            batch.tableDevice.reserve(tableBytes);
            auto* devBricks = reinterpret_cast<DevBrick*>(batch.tableHost.data());
            auto* devTiles = reinterpret_cast<Tile*>(batch.tableHost.data() + brickBytes);
            std::memcpy(batch.tableHost.data() + brickBytes + tileBytes, cellFlags.data(), cellFlags.size());
            std::size_t tile = 0, cellsAt = brickBytes + tileBytes;
            processed = 0;
            batch.uploadBytes = 0;
            batch.uploads = 0;
            VX_CUDA_CHECK(cudaEventRecord(batch.start.get(), s));
            const int* slotDims = m_atlas.dims();
            for (std::size_t i = 0; i < bricks.size(); ++i) {
                const BrickDesc& d = bricks[i];
                for (int a = 0; a < 3; ++a) VX_CHECK(d.dims[a] >= 1 && d.dims[a] + 1 <= slotDims[a]);
                int slot;
                if (d.stagingOffset < 0) {
                    slot = m_atlas.find(d.key);
                    VX_CHECK(slot >= 0); // acquired: pinned, so still resident
                    batch.slotsUsed.push_back(slot);
                    ++processed;
                } else {
                    slot = m_atlas.insert(d.key);
                    batch.slotsUsed.push_back(slot);
                    batch.slotsUploaded.push_back(slot);
                    ++processed;
                    const Atlas::Slot& at = m_atlas.slot(slot);
                    const std::size_t px = std::size_t(d.dims[0] + 1), py = std::size_t(d.dims[1] + 1), pz = std::size_t(d.dims[2] + 1);
                    cudaMemcpy3DParms p{};
                    p.srcPtr = make_cudaPitchedPtr(batch.stagingHost.data() + d.stagingOffset, px * sizeof(float), px, py);
                    p.dstArray = m_atlas.array(at.atlas);
                    p.dstPos = make_cudaPos(std::size_t(at.x), std::size_t(at.y), std::size_t(at.z));
                    p.extent = make_cudaExtent(px, py, pz);
                    p.kind = cudaMemcpyHostToDevice;
                    VX_CHECK(std::size_t(d.stagingOffset) + px * py * pz <= batch.stagingHost.size());
                    VX_CUDA_CHECK(cudaMemcpy3DAsync(&p, s));
                    batch.uploadBytes += px * py * pz * sizeof(float);
                    ++batch.uploads;
                }
                const Atlas::Slot& at = m_atlas.slot(slot);
                DevBrick& b = devBricks[i];
                b.box = d.box;
                b.dataLo = d.dataLo;
                b.texOrigin = {float(at.x) + 0.5f, float(at.y) + 0.5f, float(at.z) + 0.5f};
                b.scale = d.scale;
                b.offset = d.offset;
                b.levelExtent = d.levelExtent;
                b.nx = d.dims[0], b.ny = d.dims[1], b.nz = d.dims[2];
                // (3 axes x 1/512 voxel x the range; the filter's own rounding: a few ulps of the largest value)
                b.filterError = (d.valueHi - d.valueLo) * (3.0f / 512.0f) * 1.01f +
                                8.0f * FLT_EPSILON * std::max(std::fabs(d.valueLo), std::fabs(d.valueHi));
                b.level = d.level;
                b.atlas = at.atlas;
                b.px1 = d.px1;
                b.py1 = d.py1;
                b.nearT = d.nearT;
                const std::size_t cells = std::size_t(d.cells[0]) * std::size_t(d.cells[1]) * std::size_t(d.cells[2]);
                b.cellsAt = cells ? int(cellsAt) : -1;
                b.mx = d.cells[0], b.my = d.cells[1], b.mz = d.cells[2];
                cellsAt += cells;
                for (int y = d.py0; y < d.py1; y += kTileH)
                    for (int x = d.px0; x < d.px1; x += kTileW) devTiles[tile++] = {int(i), x, y};
            }
            VX_CHECK(tile == tiles && cellsAt == tableBytes);
            const std::uint64_t tTables = tStart ? trace::nowNs() : 0;
            VX_CUDA_CHECK(cudaMemcpyAsync(batch.tableDevice.data(), batch.tableHost.data(), tableBytes, cudaMemcpyHostToDevice, s));
            VX_CUDA_CHECK(cudaEventRecord(batch.uploaded.get(), s));

            const FrameConst f = frameConst();
            Output out{};
            if (m_config.reduceOnGpu) {
                out.fragments = m_frameFragments.data();
                out.capacity = m_folds ? 0 : m_fragmentCapacity;
                out.count = m_frameCounters.data();
                out.pixelCounts = m_pixelCounts.data();
            } else {
                const std::size_t bytes = footprint * m_fragmentBytes;
                batch.fragmentsDevice.reserve(std::max<std::size_t>(bytes, 64));
                batch.fragmentsHost.reserve(std::max<std::size_t>(bytes, 64));
                VX_CUDA_CHECK(cudaMemsetAsync(batch.countersDevice.data(), 0, 2 * sizeof(unsigned long long), s));
                out.fragments = batch.fragmentsDevice.data();
                out.capacity = footprint;
                out.count = batch.countersDevice.data();
            }
            const unsigned char* table = batch.tableDevice.data();
            const auto* bricksDev = reinterpret_cast<const DevBrick*>(table);
            const auto* tilesDev = reinterpret_cast<const Tile*>(table + brickBytes);
            if (tiles > 0) {
                const Atlases tex = m_atlas.textures();
                dispatch(hd::Techniques{}, m_frame.technique, m_techniqueState.data(), [&](const auto& tech) {
                    using Tech = std::decay_t<decltype(tech)>;
                    if (m_config.reduceOnGpu) castBricks<Tech, true><<<unsigned(tiles), kTileThreads, 0, s>>>(f, tech, bricksDev, tilesDev, table, tex, out);
                    else castBricks<Tech, false><<<unsigned(tiles), kTileThreads, 0, s>>>(f, tech, bricksDev, tilesDev, table, tex, out);
                });
                VX_CUDA_CHECK_LAUNCH("castBricks");
            }
            VX_CUDA_CHECK(cudaEventRecord(batch.cast.get(), s));
            // Only batches that upload: the host reads bricks only for those (resident frames copy nothing).
            batch.snapshot = m_frame.occlusionSnapshots && batch.uploads > 0;
            if (batch.snapshot) {
                // Streams share one device snapshot: an entry is written whole, and every value
                // any copy sees is one of this frame's upper bounds (Caster::stopDistances).
                const int pixels = m_frame.rays.width * m_frame.rays.height;
                snapshotStops<<<unsigned(ceilDiv(pixels, 256)), 256, 0, s>>>(m_rays.data(), m_opaque.data(), pixels, m_stops.data());
                VX_CUDA_CHECK_LAUNCH("snapshotStops");
                copyAsync(m_stopsHost, m_stops, std::size_t(pixels), s);
            }
            if (!m_config.reduceOnGpu)
                VX_CUDA_CHECK(cudaMemcpyAsync(batch.countersHost.data(), batch.countersDevice.data(), 2 * sizeof(unsigned long long),
                                              cudaMemcpyDeviceToHost, s));
            VX_CUDA_CHECK(cudaEventRecord(batch.done.get(), s));
            m_bricksResident.fetch_add(std::int64_t(bricks.size()) - batch.uploads, std::memory_order_relaxed);
            if (tStart) { // host time of the two halves of a submit: tables (and upload calls), then enqueueing
                trace::record("tables", tStart, tTables, -1, tableBytes);
                trace::record("enqueue", tTables, trace::nowNs());
            }
        } catch (...) {
            // The caller gets the error and no callbacks: give back every pin it handed over.
            for (int slot : batch.slotsUploaded) m_atlas.forget(slot);
            for (int slot : batch.slotsUsed) m_atlas.release(slot);
            for (std::size_t i = processed; i < bricks.size(); ++i)
                if (bricks[i].stagingOffset < 0) m_atlas.releaseKey(bricks[i].key);
            batch.slotsUsed.clear();
            throw;
        }
        batch.callbacks = std::move(callbacks);
        batch.id = m_batchIds.fetch_add(1);
        {
            std::lock_guard lock(m_queueMutex);
            m_queue.push_back(&batch);
        }
        m_queueCv.notify_one();
    }

    Reduced finishFrame() override
    {
        NvtxRange nvtx("reduce");
        VX_CHECK(m_config.reduceOnGpu);
        VX_CUDA_CHECK(cudaSetDevice(m_config.device));
        rethrowPending();
        cudaStream_t s = m_streams[0];
        const int W = m_frame.rays.width, H = m_frame.rays.height;
        const unsigned pixels = unsigned(W) * unsigned(H);
        VX_CUDA_CHECK(cudaMemcpyAsync(m_frameCountersHost.data(), m_frameCounters.data(), 2 * sizeof(unsigned long long), cudaMemcpyDeviceToHost, s));
        VX_CUDA_CHECK(cudaStreamSynchronize(s));
        const unsigned long long count = m_frameCountersHost.data()[0];
        m_samples = std::int64_t(m_frameCountersHost.data()[1]);
        m_fragments = std::int64_t(count);
        trace::ScopedSpan span("reduce", -1, count * m_fragmentBytes);
        Reduced out;
        if (m_folds) {
            m_foldedHost.reserve(pixels);
            VX_CUDA_CHECK(cudaMemcpyAsync(m_foldedHost.data(), m_pixelCounts.data(), pixels * sizeof(unsigned), cudaMemcpyDeviceToHost, s));
            VX_CUDA_CHECK(cudaStreamSynchronize(s));
            out.folded = m_foldedHost.data();
            return out;
        }
        if (count > m_fragmentCapacity) {
            m_fragmentsNeeded = std::size_t(double(count) * 1.2);
            out.complete = false;
            return out;
        }
        std::size_t tempBytes = 0;
        VX_CUDA_CHECK(cub::DeviceScan::ExclusiveSum(nullptr, tempBytes, m_pixelCounts.data(), m_pixelOffsets.data(), int(pixels), s));
        m_scanTemp.reserve(tempBytes);
        VX_CUDA_CHECK(cub::DeviceScan::ExclusiveSum(m_scanTemp.data(), tempBytes, m_pixelCounts.data(), m_pixelOffsets.data(), int(pixels), s));
        VX_CUDA_CHECK(cudaMemsetAsync(m_cursor.data(), 0, pixels * sizeof(unsigned), s));
        m_image.reserve(pixels);
        const hd::TfTable tf = frameConst().tf;
        dispatch(hd::Techniques{}, m_frame.technique, m_techniqueState.data(), [&](const auto& tech) {
            using Fragment = typename std::decay_t<decltype(tech)>::Fragment;
            auto* sorted = reinterpret_cast<Fragment*>(m_sortedFragments.data());
            if (count > 0) {
                scatterFragments<<<unsigned(ceilDiv(int(count), 256)), 256, 0, s>>>(reinterpret_cast<const Fragment*>(m_frameFragments.data()),
                                                                                  unsigned(count), m_pixelOffsets.data(), m_cursor.data(), sorted);
                VX_CUDA_CHECK_LAUNCH("scatterFragments");
            }
            reducePixels<<<unsigned(ceilDiv(int(pixels), 256)), 256, 0, s>>>(tech, tf, sorted, m_pixelOffsets.data(), m_pixelCounts.data(), pixels,
                                                                            m_image.data());
            VX_CUDA_CHECK_LAUNCH("reducePixels");
        });
        m_imageHost.reserve(pixels);
        VX_CUDA_CHECK(cudaMemcpyAsync(m_imageHost.data(), m_image.data(), pixels * sizeof(float4), cudaMemcpyDeviceToHost, s));
        VX_CUDA_CHECK(cudaStreamSynchronize(s));
        out.rgba = reinterpret_cast<const float*>(m_imageHost.data());
        return out;
    }

    float* stopDistances() override { return m_stopsValid.load() ? m_stopsHost.data() : nullptr; }

    CasterCounters counters() const override
    {
        CasterCounters c;
        c.samples = m_samples.load();
        c.fragments = m_fragments.load();
        c.bytesUploaded = m_bytesUploaded.load();
        c.bricksUploaded = m_bricksUploaded.load();
        c.bricksResident = m_bricksResident.load();
        return c;
    }

private:
    FrameConst frameConst() const
    {
        FrameConst f{};
        static_cast<hd::FrameParams&>(f) = m_frame.params;
        f.rays = m_rays.data();
        f.opaqueU = m_opaque.data();
        f.tf.rgbaStep = m_tfStep.data();
        f.tf.alphaUnit = m_tfUnit.data();
        f.width = m_frame.rays.width;
        f.height = m_frame.rays.height;
        f.preint.rgba = m_frame.params.preint.rgba ? m_preint.data() : nullptr;
        return f;
    }

    void completionLoop()
    {
        cudaSetDevice(m_config.device); // checked at first use below: an error here shows there too
        for (;;) {
            CudaBatch* batch = nullptr;
            {
                std::unique_lock lock(m_queueMutex);
                m_queueCv.wait(lock, [&] { return m_stop || !m_queue.empty(); });
                if (m_queue.empty()) return; // stopping, nothing left
                batch = m_queue.front();
                m_queue.pop_front();
            }
            std::exception_ptr error;
            try {
                VX_CUDA_CHECK(cudaEventSynchronize(batch->done.get()));
                std::size_t count = 0;
                if (!m_config.reduceOnGpu) {
                    count = std::size_t(batch->countersHost.data()[0]);
                    m_samples.fetch_add(std::int64_t(batch->countersHost.data()[1]), std::memory_order_relaxed);
                    m_fragments.fetch_add(std::int64_t(count), std::memory_order_relaxed);
                    const std::size_t size = m_fragmentBytes;
                    VX_CHECK(count * size <= batch->fragmentsDevice.bytes());
                    cudaStream_t s = m_streams[std::size_t(batch->stream)];
                    if (count > 0) {
                        VX_CUDA_CHECK(cudaMemcpyAsync(batch->fragmentsHost.data(), batch->fragmentsDevice.data(), count * size,
                                                      cudaMemcpyDeviceToHost, s));
                    }
                    VX_CUDA_CHECK(cudaEventRecord(batch->copied.get(), s));
                    VX_CUDA_CHECK(cudaEventSynchronize(batch->copied.get()));
                    if (count > 0 && batch->callbacks.sink) batch->callbacks.sink(batch->fragmentsHost.data(), count);
                }
                if (batch->snapshot) m_stopsValid.store(true); // its copy is done (before batch->done)
                m_bytesUploaded.fetch_add(batch->uploadBytes, std::memory_order_relaxed);
                m_bricksUploaded.fetch_add(batch->uploads, std::memory_order_relaxed);
                if (trace::enabled()) recordSpans(*batch, count);
            } catch (...) {
                error = std::current_exception();
                for (int slot : batch->slotsUploaded) m_atlas.forget(slot);
            }
            for (int slot : batch->slotsUsed) m_atlas.release(slot);
            batch->slotsUsed.clear();
            BatchCallbacks cb = std::move(batch->callbacks);
            batch->callbacks = {};
            if (error) {
                std::lock_guard lock(m_errorMutex);
                if (!m_pending) m_pending = error;
            }
            try {
                if (cb.done) cb.done(error);
            } catch (...) {
                std::lock_guard lock(m_errorMutex);
                if (!m_pending) m_pending = std::current_exception();
            }
        }
    }

    /// Stream-track spans from the batch's events, placed on the host clock through the
    /// frame-start event (recorded and waited for by beginFrame).
    void recordSpans(CudaBatch& b, std::size_t count)
    {
        const auto at = [&](const Event& e) {
            float ms = 0;
            if (cudaEventElapsedTime(&ms, m_frameStart->get(), e.get()) != cudaSuccess) return std::uint64_t(0);
            return m_frameStartNs + std::uint64_t(std::max(0.0f, ms) * 1e6f);
        };
        const std::uint32_t track = m_streamTracks[std::size_t(b.stream)];
        const std::uint64_t t0 = at(b.start), t1 = at(b.uploaded), t2 = at(b.cast), t3 = at(b.done);
        if (!t0 || !t1 || !t2 || !t3) return;
        trace::recordOnTrack(track, "upload", t0, t1, b.id, b.uploadBytes);
        trace::recordOnTrack(track, "map", t1, t2, b.id, 0);
        if (!m_config.reduceOnGpu) {
            const std::uint64_t t4 = at(b.copied);
            const std::size_t size = m_fragmentBytes;
            if (t4) trace::recordOnTrack(track, "download", t2, std::max(t3, t4), b.id, count * size);
        }
    }

    void rethrowPending()
    {
        std::exception_ptr e;
        {
            std::lock_guard lock(m_errorMutex);
            std::swap(e, m_pending);
        }
        if (e) std::rethrow_exception(e);
    }

    CasterConfig m_config;
    std::string m_name;
    std::size_t m_budget = 0;
    std::vector<cudaStream_t> m_streams;
    std::vector<std::uint32_t> m_streamTracks;
    std::atomic<int> m_nextStream{0};
    std::atomic<std::int64_t> m_batchIds{0};
    int m_maxBricks = 1, m_maxUploads = 1;
    Atlas m_atlas;
    FrameSetup m_frame{};
    std::unique_ptr<Event> m_frameStart; ///< made after cudaSetDevice: events belong to a device
    std::uint64_t m_frameStartNs = 0;

    DeviceBuffer<hd::RaySetup<float>> m_rays;
    DeviceBuffer<unsigned> m_opaque;
    DeviceBuffer<float> m_stops; ///< snapshots of ray entry + m_opaque (Caster::stopDistances)
    PinnedBuffer<float> m_stopsHost;
    std::atomic<bool> m_stopsValid{false};
    DeviceBuffer<float> m_tfStep, m_tfUnit, m_preint;
    const float* m_preintSource = nullptr;
    DeviceBuffer<unsigned long long> m_frameCounters;
    PinnedBuffer<unsigned long long> m_frameCountersHost;
    std::vector<unsigned char> m_techniqueState; ///< the frame technique's value (FrameSetup::techniqueState)
    std::size_t m_fragmentBytes = 0;             ///< sizeof its Fragment
    bool m_folds = false;                        ///< its fragments fold by atomicMax (hd::FoldsOnDevice)
    DeviceBuffer<unsigned char> m_frameFragments, m_sortedFragments; ///< reduce on GPU: the frame's fragments
    std::size_t m_fragmentCapacity = 0;          ///< fragments m_frameFragments holds
    DeviceBuffer<unsigned> m_pixelCounts, m_pixelOffsets, m_cursor;
    PinnedBuffer<std::uint32_t> m_foldedHost; ///< folding techniques: the pixels' words (Reduced::folded)
    DeviceBuffer<unsigned char> m_scanTemp;
    DeviceBuffer<float4> m_image;
    PinnedBuffer<float4> m_imageHost;
    std::size_t m_fragmentsNeeded = 0;

    std::atomic<std::int64_t> m_samples{0}, m_fragments{0}, m_bricksUploaded{0}, m_bricksResident{0};
    std::atomic<std::uint64_t> m_bytesUploaded{0};

    std::mutex m_readyMutex;
    std::vector<std::unique_ptr<BatchResources>> m_readyBatches; ///< made by warmUp, handed out by newBatch
    std::mutex m_queueMutex;
    std::condition_variable m_queueCv;
    std::deque<CudaBatch*> m_queue;
    bool m_stop = false;
    std::thread m_completion;
    std::mutex m_errorMutex;
    std::exception_ptr m_pending;
};

} // namespace

std::unique_ptr<Caster> makeCudaCaster(const CasterConfig& config) { return std::make_unique<CudaCaster>(config); }

} // namespace vx::gpu
