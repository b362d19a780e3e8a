/// @file stages/mappers.hpp
/// @brief The rendering parts plugged into pipeline::MapReduce: the brick source (read +
///        assemble), the DVR and MIP mappers (CPU backend) and their reducers. Host compilers.
///
/// DVR and MIP are two Mapper/Reducer pairs over the same source; pipeline/ is unchanged
/// between them.
#pragma once

#include <algorithm>
#include <array>
#include <atomic>
#include <bit>
#include <cmath>
#include <limits>
#include <memory>
#include <mutex>
#include <new>
#include <optional>
#if defined(__AVX2__)
#include <immintrin.h>
#endif
#include <span>
#include <type_traits>
#include <vector>

#include <sys/mman.h>

#include <tbb/blocked_range2d.h>
#include <tbb/parallel_for.h>

#include "gpu/hd/fragment.hpp"
#include "gpu/hd/preintegration.hpp"
#include "gpu/hd/raycast.hpp"
#include "stages/dvr_packet.hpp"
#include "pipeline/mapreduce.hpp"
#include "pipeline/trace.hpp"
#include "stages/frame_plan.hpp"
#include "stages/transfer_table.hpp"
#include "storage/progress.hpp"
#include "storage/volume.hpp"

namespace vx::stages {

/// DvrFragment::seq bit: the ray reached ert inside this fragment (segment indices stay
/// below 2^31: render() bounds the samples per ray).
inline constexpr std::uint32_t kTerminated = 0x80000000u;

/// Per-frame constants every mapper task reads.
struct FrameContext {
    const hd::RaySetup<float>* rays = nullptr; ///< per pixel (y * width + x); length 0: misses
    hd::VolumeFrame<float> volume;
    hd::SegmentGrid<float> grid; ///< without jitter, every pixel's grid; with it, grid.dt is the step
    bool jitter = false;         ///< per-pixel grids (gridAt): SegmentGrid::first from the pixel's hash
    hd::TfTable tf;
    /// DVR interior segments from the pre-integrated table (hd::marchDvrPreintegrated);
    /// preint.rgba == nullptr: the midpoint rule.
    hd::PreintTable preint{nullptr, 0, 0, 0};
    const TransferTable* table = nullptr;
    float invUnit = 1;     ///< 1 / opacity unit (world)
    float stopT = 0;       ///< transmittance at which a ray stops (1 - ert)
    float skipMargin = 0;  ///< widens value ranges in transparency tests (pre-integration: one table cell)
    int width = 0, height = 0;
    /// The frame's camera and the volume's geometry (world = origin + index * spacing):
    /// footprints of the parts of bricks that clippedBox leaves. nullptr: none.
    const Camera* camera = nullptr;
    const VolumeGeometry* geometry = nullptr;
    bool skipEmpty = true;
    bool packets = true; ///< eight-ray AVX2 packets where built (same bits as the scalar loop)
    /// DVR: per pixel, offset u of the sample where some fragment reached ert (+inf: none
    /// yet). Written by the mapper, read by the source to leave occluded bricks unread.
    std::atomic<float>* opaqueU = nullptr;
    /// DVR with --ert-scope ray: per pixel, the product of the transmittances of the
    /// fragments this rank has finished so far and the end of the furthest of them
    /// (packFront); nullptr: early termination per fragment. See DvrMapper.
    std::atomic<std::uint64_t>* frontT = nullptr;

    /// The sample grid of pixel (x, y): the same for every brick (hd::jitteredGrid).
    hd::SegmentGrid<float> gridAt(int x, int y) const { return jitter ? hd::jitteredGrid(grid.dt, x, y) : grid; }
    /// Whether values in [lo, hi] (widened by skipMargin) get any opacity: false lets a brick
    /// or macrocell of that range be skipped.
    bool anyOpacity(float lo, float hi) const { return table->anyAlpha(lo - skipMargin, hi + skipMargin); }
};

/// FrameContext::frontT entries: the first segment after every fragment in the product (high
/// half) and the product's bits (low half).
inline constexpr std::uint64_t packFront(std::uint32_t end, float t) noexcept
{
    return (std::uint64_t(end) << 32) | std::bit_cast<std::uint32_t>(t);
}
inline constexpr std::uint64_t kFrontNone = packFront(0, 1.0f);

/// Macrocell edge in voxel cells for empty-space skipping inside a brick.
inline constexpr int kMacroCell = 8;

/// hd::MacroCells::reach of a grid of nx * ny * nz flags (x fastest): each cell's Chebyshev
/// distance in cells to the nearest cell whose flag differs, capped at 255 (a grid all of one
/// kind gets the cap). Two chamfer passes over the 26 neighbours give the chessboard distance
/// exactly; one pass each for the distance to an empty and to a non-empty cell.
inline void macrocellReach(const unsigned char* empty, int nx, int ny, int nz, unsigned char* reach)
{
    const std::size_t n = std::size_t(nx) * std::size_t(ny) * std::size_t(nz);
    thread_local std::vector<unsigned char> toOther;
    toOther.resize(2 * n);
    unsigned char* d[2] = {toOther.data(), toOther.data() + n}; // [0]: to a non-empty cell, [1]: to an empty one
    for (std::size_t i = 0; i < n; ++i) {
        d[0][i] = empty[i] ? 255 : 0;
        d[1][i] = empty[i] ? 0 : 255;
    }
    const auto at = [&](int x, int y, int z) { return (std::size_t(z) * std::size_t(ny) + std::size_t(y)) * std::size_t(nx) + std::size_t(x); };
    for (unsigned char* dist : d) {
        for (int pass = 0; pass < 2; ++pass) {
            const int s = pass == 0 ? 1 : -1; // forward: the 13 neighbours before a cell; backward: after
            for (int zi = 0; zi < nz; ++zi)
                for (int yi = 0; yi < ny; ++yi)
                    for (int xi = 0; xi < nx; ++xi) {
                        const int x = pass == 0 ? xi : nx - 1 - xi, y = pass == 0 ? yi : ny - 1 - yi, z = pass == 0 ? zi : nz - 1 - zi;
                        unsigned char& c = dist[at(x, y, z)];
                        if (c == 0) continue;
                        int best = c;
                        for (int dz = -1; dz <= 0; ++dz)
                            for (int dy = -1; dy <= 1; ++dy)
                                for (int dx = -1; dx <= 1; ++dx) {
                                    if (dz == 0 && (dy > 0 || (dy == 0 && dx >= 0))) continue; // not before the cell
                                    const int qx = x + s * dx, qy = y + s * dy, qz = z + s * dz;
                                    if (qx < 0 || qy < 0 || qz < 0 || qx >= nx || qy >= ny || qz >= nz) continue;
                                    best = std::min(best, dist[at(qx, qy, qz)] + 1);
                                }
                        c = static_cast<unsigned char>(std::min(best, 255));
                    }
        }
    }
    for (std::size_t i = 0; i < n; ++i) reach[i] = empty[i] ? d[0][i] : d[1][i];
}

/// Finite value ranges of each brick and of its macrocells, kept across frames (bricks do
/// not change, the transfer function may).
struct BrickRange {
    float lo = 0, hi = 0;
    bool known = false;
    bool anyFinite = false;
    int mx = 0, my = 0, mz = 0;       ///< macrocells per axis
    std::vector<float> macroLoHi;     ///< per macrocell (x fastest): lo, hi (+inf, -inf if no finite voxel)
    std::int64_t nonFinite = 0;       ///< NaN/Inf voxels the brick owns (level 0; each voxel has one owner)
    /// Macrocell flags under the renderer's transfer function (fixed for its lifetime) and,
    /// for the CPU's 16-lane loop, their reach: worked out once a brick (knowCells), so that
    /// resident frames do not recompute them.
    std::vector<unsigned char> emptyCells, cellReach;
    std::size_t emptyCellCount = 0;
    bool cellsKnown = false;
    /// The box of macrocells that are not empty, [lo, hi] per axis (with cellsKnown and any
    /// such cell): outside it every sample adds exactly nothing (clippedBox).
    std::array<int, 3> occupiedLo{}, occupiedHi{};
};

/// r's macrocell flags under ctx's transfer function, the first time only; with reach also
/// their reach where any cell is empty (the CUDA loop takes none: a 128^3 brick's 4096 cells
/// would be transformed for nothing). Called by the brick's own mapper (one a frame).
inline void knowCells(const FrameContext& ctx, BrickRange& r, bool reach)
{
    if (!r.cellsKnown) {
        const std::size_t cells = r.macroLoHi.size() / 2;
        r.emptyCells.resize(cells);
        r.emptyCellCount = 0;
        r.occupiedLo = {r.mx, r.my, r.mz};
        r.occupiedHi = {-1, -1, -1};
        for (std::size_t i = 0; i < cells; ++i) {
            const float lo = r.macroLoHi[2 * i], hi = r.macroLoHi[2 * i + 1];
            r.emptyCells[i] = !(lo <= hi) || !ctx.anyOpacity(lo, hi);
            r.emptyCellCount += r.emptyCells[i];
            if (!r.emptyCells[i]) {
                const int c[3] = {int(i % std::size_t(r.mx)), int(i / std::size_t(r.mx) % std::size_t(r.my)),
                                  int(i / (std::size_t(r.mx) * std::size_t(r.my)))};
                for (int a = 0; a < 3; ++a) {
                    r.occupiedLo[a] = std::min(r.occupiedLo[a], c[a]);
                    r.occupiedHi[a] = std::max(r.occupiedHi[a], c[a]);
                }
            }
        }
        r.cellsKnown = true;
    }
    if (reach && r.emptyCellCount > 0 && r.cellReach.size() != r.emptyCells.size()) {
        r.cellReach.resize(r.emptyCells.size());
        macrocellReach(r.emptyCells.data(), r.mx, r.my, r.mz, r.cellReach.data());
    }
}

/// The part of a level-0 brick's owned box where a sample can have opacity: the box cut to
/// the faces of its occupied macrocells (r.occupiedLo/Hi, cells over the data view from lo),
/// plus a margin. Every sample it drops lies in an empty cell at least the margin away from
/// any other, so it would add exactly nothing (the margin covers the rounding between the
/// ownership test's positions and the march's). A ray that meets only the cut-away part is
/// not set up at all: on supernova 256^3 the eight corner bricks hold opacity in a 16^3
/// corner of 64^3, the edge bricks in 40 x 40 x 64. Ownership stays exclusive: the cut box
/// owns a subset of what the brick does.
inline hd::BrickBox<float> clippedBox(const hd::BrickBox<float>& box, const BrickRange& r, const hd::Vec3f& lo)
{
    hd::BrickBox<float> c = box;
    const int n[3] = {r.mx, r.my, r.mz};
    const auto margin = [](float at) { return 1.0f / 64.0f + std::fabs(at) * 0x1p-16f; };
    for (int a = 0; a < 3; ++a) {
        if (r.occupiedLo[a] > 0) {
            const float face = lo[a] + float(kMacroCell * r.occupiedLo[a]);
            c.lo[a] = std::max(box.lo[a], face - margin(face));
        }
        if (r.occupiedHi[a] < n[a] - 1) {
            const float face = lo[a] + float(kMacroCell * (r.occupiedHi[a] + 1));
            if (face + margin(face) < box.hi[a]) {
                c.hi[a] = face + margin(face);
                c.closedHi &= ~(1 << a);
            }
        }
    }
    return c;
}

/// One brick's voxels (owned box plus apron) as float32, x fastest, and their finite range.
/// base points either into `voxels` (assembled from the file) or into the brick cache.
struct BrickSlot {
    std::vector<float> voxels;
    std::shared_ptr<const float> cached; ///< the brick cache's copy, when it has one
    const float* base = nullptr;
    long strideY = 0, strideZ = 0;
    float lo = 0, hi = 0;
    bool anyFinite = false;
    BrickRange* range = nullptr; ///< the brick's cached ranges (macrocells included)
    bool occluded = false;             ///< not read: everything behind terminated rays
};

/// Assembled bricks kept across frames, [level][brick id], up to a byte budget (what does not
/// fit is assembled again each frame). Dense bricks sample faster than a window into a whole
/// resident volume would (they stay in cache), so this is how a volume that fits in memory
/// is held. Different bricks may be inserted concurrently; one brick is loaded once a frame.
///
/// The bricks live in large blocks backed by transparent huge pages where the system grants
/// them (madvise): a ray crosses a brick's z-slices 17 KiB apart at 64^3, one 4 KiB page
/// each, and the CPU DVR mapper spent a good share of its time on TLB misses (frames 10-15%
/// faster with huge pages).
class BrickCache {
public:
    using Brick = std::shared_ptr<const float>;
    void configure(std::size_t levels, std::size_t bricks, std::size_t capacityBytes)
    {
        if (m_bricks.size() == levels && (levels == 0 || m_bricks[0].size() == bricks) && m_capacity == capacityBytes) return;
        m_bricks.assign(levels, std::vector<Entry>(bricks));
        m_capacity = capacityBytes;
        m_bytes = 0;
        std::lock_guard<std::mutex> lock(m_mutex);
        m_block.reset();
        m_blockUsed = m_blockSize = 0;
    }
    /// The kept brick of `count` floats, or nullptr.
    Brick find(int level, std::int64_t id, std::size_t count) const
    {
        const Entry& e = m_bricks[std::size_t(level)][std::size_t(id)];
        return e.count == count ? e.data : nullptr;
    }
    /// Room for a brick of `count` floats if it fits the budget, kept from now on (the caller
    /// fills it before anyone can find it: a brick is loaded once a frame); else nullptr.
    float* insert(int level, std::int64_t id, std::size_t count)
    {
        const std::size_t bytes = count * sizeof(float);
        if (m_bytes.fetch_add(bytes) + bytes > m_capacity) {
            m_bytes.fetch_sub(bytes);
            return nullptr;
        }
        Brick data = allocate(bytes);
        float* p = const_cast<float*>(data.get());
        m_bricks[std::size_t(level)][std::size_t(id)] = Entry{std::move(data), count};
        return p;
    }
    std::size_t bytes() const noexcept { return m_bytes.load(); }

private:
    struct Entry {
        Brick data;
        std::size_t count = 0;
    };
    static constexpr std::size_t kHuge = std::size_t(2) << 20;
    static constexpr std::size_t kBlock = std::size_t(64) << 20;
    /// One block of memory aligned to the huge-page size, advised to the kernel as such.
    struct Block {
        explicit Block(std::size_t n) : size(n)
        {
            base = static_cast<float*>(::operator new(n, std::align_val_t(kHuge)));
#if defined(MADV_HUGEPAGE)
            ::madvise(base, n, MADV_HUGEPAGE); // advice only: without it the pages are small
#endif
        }
        ~Block() { ::operator delete(base, std::align_val_t(kHuge)); }
        Block(const Block&) = delete;
        Block& operator=(const Block&) = delete;
        float* base;
        std::size_t size;
    };
    /// Bricks are carved out of shared blocks (a brick keeps its block alive); 64-byte aligned.
    Brick allocate(std::size_t bytes)
    {
        const std::size_t need = (bytes + 63) / 64 * 64;
        std::lock_guard<std::mutex> lock(m_mutex);
        if (!m_block || m_blockUsed + need > m_blockSize) {
            const std::size_t size = std::max(kBlock, (need + kHuge - 1) / kHuge * kHuge);
            m_block = std::make_shared<Block>(size);
            m_blockSize = size;
            m_blockUsed = 0;
        }
        const float* p = m_block->base + m_blockUsed / sizeof(float);
        m_blockUsed += need;
        return Brick(m_block, p);
    }

    std::vector<std::vector<Entry>> m_bricks;
    std::size_t m_capacity = 0;
    std::atomic<std::size_t> m_bytes{0};
    std::mutex m_mutex; ///< guards the current block
    std::shared_ptr<Block> m_block;
    std::size_t m_blockUsed = 0, m_blockSize = 0;
};

/// Chunk source: yields the frame plan's bricks in order, loads each into a slot.
class BrickSource {
public:
    using Item = BrickTask;
    using Slot = BrickSlot;

    /// levels[k] is level k of detail (levels[0] the full-resolution volume); ranges[k] caches
    /// the value ranges of level k's bricks.
    BrickSource(std::vector<const storage::VolumeSource*> levels, const std::vector<BrickTask>& bricks,
                std::vector<std::vector<BrickRange>>& ranges, BrickCache& cache)
        : m_levels(std::move(levels)), m_bricks(bricks), m_ranges(ranges), m_cache(cache)
    {
    }
    bool next(Item& item)
    {
        if (m_next == m_bricks.size()) return false;
        item = m_bricks[m_next++];
        return true;
    }
    /// Occlusion culling for DVR: with ctx given, a brick every ray of whose footprint already
    /// terminated in front of it is not read (its fragments would all be dropped by the
    /// reducer, so the image is the same).
    void setOcclusion(const FrameContext* ctx) noexcept { m_occlusion = ctx; }
    /// Multiplies every voxel by s (a power of two, so exactly) as it is assembled; the
    /// renderer sets it when the value span would overflow float arithmetic.
    void setValueScale(float s) noexcept { m_valueScale = s; }
    /// Counts each loaded (or occluded) brick's voxel bytes on a progress bar (long renders).
    void setProgress(storage::ProgressBar* bar) noexcept { m_progress = bar; }

    void load(const Item& t, Slot& slot) { load(t, slot, nullptr, 0, 0); }

    /// As load(t, slot), assembling into `into` (rows intoY floats apart, slices intoZ) unless
    /// the brick cache keeps the brick: slot.base is then `into`.
    void load(const Item& t, Slot& slot, float* into, long intoY, long intoZ)
    {
        const storage::Index3& c = t.dataCount;
        const std::size_t n = std::size_t(c[0] * c[1] * c[2]);
        if (m_progress) m_progress->add(n * sizeof(float));
        slot.occluded = m_occlusion && occluded(t, *m_occlusion);
        if (slot.occluded) {
            m_occluded.fetch_add(1, std::memory_order_relaxed);
            return;
        }
        const storage::VolumeSource& volume = *m_levels[std::size_t(t.level)];
        slot.strideY = long(c[0]);
        slot.strideZ = long(c[0] * c[1]);
        slot.cached = m_cache.find(t.level, t.id, n);
        if (slot.cached) {
            slot.base = slot.cached.get();
            m_cacheHits.fetch_add(1, std::memory_order_relaxed);
        } else {
            pipeline::trace::ScopedSpan span("assemble", t.id, n * sizeof(float));
            // Assembled straight into the cache when it keeps the brick, else into `into` or the slot.
            float* dst = m_cache.insert(t.level, t.id, n);
            if (dst != nullptr) {
                slot.cached = m_cache.find(t.level, t.id, n);
            } else if (into != nullptr) {
                dst = into;
                slot.strideY = intoY;
                slot.strideZ = intoZ;
            } else {
                slot.voxels.resize(n);
                dst = slot.voxels.data();
            }
            // Ranges not known yet are measured block by block as the read writes them (from
            // cache; a pass afterwards read the brick back from memory), unless a value scale
            // is still to be applied.
            BrickRange& r = m_ranges[std::size_t(t.level)][std::size_t(t.id)];
            std::optional<RangeSink> sink;
            if (!r.known && m_valueScale == 1.0f) sink.emplace(t, dst, slot.strideY, slot.strideZ, r);
            volume.readStrided(t.dataLo, t.dataCount, dst, slot.strideY, slot.strideZ, sink ? &*sink : nullptr);
            if (sink) sink->finish();
            if (m_valueScale != 1.0f)
                for (std::int64_t z = 0; z < c[2]; ++z)
                    for (std::int64_t y = 0; y < c[1]; ++y) {
                        float* row = dst + z * slot.strideZ + y * slot.strideY;
                        for (std::int64_t x = 0; x < c[0]; ++x) row[x] *= m_valueScale;
                    }
            slot.base = dst;
            m_bytesRead.fetch_add(n * sizeof(float), std::memory_order_relaxed);
        }
        BrickRange& r = m_ranges[std::size_t(t.level)][std::size_t(t.id)];
        if (!r.known) measure(t, slot, c, r); // (its own "measure" span)
        if (t.level == 0) m_nonFinite.fetch_add(r.nonFinite, std::memory_order_relaxed);
        slot.anyFinite = r.anyFinite;
        slot.lo = r.lo;
        slot.hi = r.hi;
        slot.range = &r;
    }
    /// Decodes what load(t) will read into the level's chunk cache (Volume::prefetch), so
    /// that the load finds it ready. Thread-safe; errors are left for load() to report.
    void prefetch(const BrickTask& t) const
    {
        pipeline::trace::ScopedSpan span("prefetch", t.id);
        m_levels[std::size_t(t.level)]->prefetch(t.dataLo, t.dataCount);
    }
    /// Bytes prefetched chunks may take in level's cache without pushing out chunks still to be read.
    std::size_t prefetchRoom(int level) const noexcept { return m_levels[std::size_t(level)]->cacheCapacity() / 4; }
    std::size_t bytesRead() const noexcept { return m_bytesRead.load(); }
    std::int64_t occludedBricks() const noexcept { return m_occluded.load(); }
    std::int64_t cachedBricks() const noexcept { return m_cacheHits.load(); }
    /// NaN/Inf voxels owned by the level-0 bricks loaded this frame (rendered transparent).
    std::int64_t nonFiniteVoxels() const noexcept { return m_nonFinite.load(); }

private:
    static bool occluded(const BrickTask& t, const FrameContext& c)
    {
        const float nearT = float(t.nearT) - 0.5f * c.grid.dt; // as DvrMapper's per-pixel test
        for (int y = t.py0; y < t.py1; ++y)
            for (int x = t.px0; x < t.px1; ++x) {
                const std::size_t key = std::size_t(y) * std::size_t(c.width) + std::size_t(x);
                const hd::RaySetup<float>& ray = c.rays[key];
                if (!(ray.length > 0)) continue;
                if (!(ray.tEnter + c.opaqueU[key].load(std::memory_order_relaxed) < nearT)) return false;
            }
        return true;
    }

public:
    /// Finite min/max of every macrocell (its voxels [m * M, (m + 1) * M], boundaries
    /// included, as trilinear samples inside it read them) and of the whole brick, and the
    /// non-finite voxels of its owned box (level 0): one pass over the assembled brick.
    static void measure(const BrickTask& t, const BrickSlot& slot, const storage::Index3& c, BrickRange& r)
    {
        RangeSink sink(t, slot.base, slot.strideY, slot.strideZ, r);
        sink.written({0, 0, 0}, c);
        sink.finish();
    }

private:
    /// measure() block by block as a brick is read: each block readStrided writes (a slab of
    /// partDepth() slices of a chunk's part of the brick) is measured as it is copied (copy():
    /// each row loaded from the decoded chunk once, stored, and its min/max taken), or, from
    /// readers that copy themselves, right after (written(), from cache), and merged in. A pass
    /// over the brick afterwards read it back from memory; so did measuring a chunk's whole
    /// part (1 MiB written strided): 10.8% of the host threads' time in the CUDA 1024^3 first
    /// frame on an H200, 7.7% in slabs measured after the copy (tools/bench/results/gpu-ooc.json).
    /// Blocks cover the brick once, so each macrocell's min/max over its blocks is that over the
    /// brick (test_staging, also against the definition). The rows of each (my, mz) cell pair
    /// of a block (a row on a cell boundary belongs to both sides) reduce voxel-wise into its
    /// columns held in registers (finiteColumns; copied on the first pair holding them), then
    /// each column reduces over each cell's span of x. Min/max alone let infinities in and pass
    /// NaN over, so a block holding a non-finite voxel is measured again from dst row by row
    /// (measureRows), each voxel tested and those of the owned box counted (bricks sharing an
    /// apron count each once).
    class RangeSink final : public storage::VolumeSource::BlockSink {
    public:
        RangeSink(const BrickTask& t, const float* base, long strideY, long strideZ, BrickRange& r)
            : m_t(t), m_base(base), m_strideY(strideY), m_strideZ(strideZ), m_r(r)
        {
            const storage::Index3& c = t.dataCount;
            r.mx = cellCount(c[0]), r.my = cellCount(c[1]), r.mz = cellCount(c[2]);
            r.macroLoHi.resize(std::size_t(r.mx) * std::size_t(r.my) * std::size_t(r.mz) * 2);
            for (std::size_t i = 0; i < r.macroLoHi.size(); i += 2) r.macroLoHi[i] = kInf, r.macroLoHi[i + 1] = -kInf;
            for (std::size_t a = 0; a < 3; ++a) {
                m_own0[a] = t.lo[a] - t.dataLo[a];
                m_own1[a] = t.hi[a] - t.dataLo[a] + (((t.closedHi >> a) & 1) ? 1 : 0);
            }
        }

        void written(const storage::Index3& from, const storage::Index3& to) override
        {
            // (slabs of a macrocell, as partDepth() asks of readers: the cells' columns stay small)
            for (std::int64_t z0 = from[2]; z0 < to[2]; z0 += kMacroCell) {
                const storage::Index3 slabFrom{from[0], from[1], z0}, slabTo{to[0], to[1], std::min(to[2], z0 + kMacroCell)};
                // (no src: block() only reads dst)
                block(slabFrom, slabTo, nullptr, 0, 0, const_cast<float*>(m_base) + z0 * m_strideZ + from[1] * m_strideY + from[0],
                      m_strideY, m_strideZ);
            }
        }

        bool copy(const storage::Index3& from, const storage::Index3& to, const float* src, std::int64_t srcY, std::int64_t srcZ, float* dst,
                  std::int64_t dstY, std::int64_t dstZ) override
        {
            block(from, to, src, srcY, srcZ, dst, dstY, dstZ);
            return true;
        }

        /// A macrocell's depth: a slab of a 64^3 chunk's part is 128 KiB, in L2 when told.
        std::int64_t partDepth() const noexcept override { return kMacroCell; }

        /// After the read: the brick's range and counts (BrickRange::known).
        void finish()
        {
            float lo = kInf, hi = -kInf;
            for (std::size_t i = 0; i < m_r.macroLoHi.size(); i += 2) {
                lo = std::min(lo, m_r.macroLoHi[i]);
                hi = std::max(hi, m_r.macroLoHi[i + 1]);
            }
            if (m_t.level == 0) m_r.nonFinite = m_bad;
            m_r.lo = lo;
            m_r.hi = hi;
            m_r.anyFinite = lo <= hi;
            m_r.known = true;
        }

    private:
        static constexpr float kInf = std::numeric_limits<float>::infinity();

        /// Min/max of a row's finite voxels into lo/hi voxel by voxel; returns its non-finite voxels.
        static std::int64_t row(const float* src, std::size_t w, float* __restrict lo, float* __restrict hi)
        {
            std::size_t x = 0;
            std::int64_t bad = 0;
#if defined(__AVX2__)
            const __m256 magnitude = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fffffff));
            const __m256 largest = _mm256_set1_ps(std::numeric_limits<float>::max());
            const __m256 inf = _mm256_set1_ps(kInf), negInf = _mm256_set1_ps(-kInf);
            __m256i badLanes = _mm256_setzero_si256();
            for (; x + 8 <= w; x += 8) {
                const __m256 v = _mm256_loadu_ps(src + x);
                const __m256 finite = _mm256_cmp_ps(_mm256_and_ps(v, magnitude), largest, _CMP_LE_OQ); // false for NaN, +-inf
                // (min/max return their second operand on ties, as the loop below keeps lo/hi)
                _mm256_storeu_ps(lo + x, _mm256_min_ps(_mm256_blendv_ps(inf, v, finite), _mm256_loadu_ps(lo + x)));
                _mm256_storeu_ps(hi + x, _mm256_max_ps(_mm256_blendv_ps(negInf, v, finite), _mm256_loadu_ps(hi + x)));
                badLanes = _mm256_sub_epi32(badLanes, _mm256_andnot_si256(_mm256_castps_si256(finite), _mm256_set1_epi32(-1)));
            }
            alignas(32) std::int32_t lanes[8];
            _mm256_store_si256(reinterpret_cast<__m256i*>(lanes), badLanes);
            for (std::int32_t n : lanes) bad += n;
#endif
            for (; x < w; ++x) {
                const float v = src[x];
                const bool finite = std::fabs(v) <= std::numeric_limits<float>::max();
                const float l = lo[x], h = hi[x];
                lo[x] = finite && v < l ? v : l;
                hi[x] = finite && v > h ? v : h;
                bad += !finite;
            }
            return bad;
        }

        /// lo/hi (w floats each): the voxel-wise min/max over rows[0, n), each row loaded once and
        /// copied to copies[i] where given; false when a voxel is not finite (lo/hi are then not
        /// the ranges: min/max pass NaN over and let infinities in). Sixteen columns stay in
        /// registers over the rows, so each voxel costs one load and one store, as in a copy
        /// (row() by row, three of each: the fused pass ran at half a copy's speed).
        static bool finiteColumns(const float* const* rows, float* const* copies, int n, std::size_t w, float* lo, float* hi)
        {
            std::size_t x = 0;
            bool finite = true;
#if defined(__AVX2__)
            const __m256 inf = _mm256_set1_ps(kInf), negInf = _mm256_set1_ps(-kInf);
            __m256 nan = _mm256_setzero_ps();
            for (; x + 32 <= w; x += 32) {
                __m256 l0 = inf, l1 = inf, l2 = inf, l3 = inf, h0 = negInf, h1 = negInf, h2 = negInf, h3 = negInf;
                for (int i = 0; i < n; ++i) {
                    const float* s = rows[i] + x;
                    const __m256 v0 = _mm256_loadu_ps(s), v1 = _mm256_loadu_ps(s + 8), v2 = _mm256_loadu_ps(s + 16), v3 = _mm256_loadu_ps(s + 24);
                    if (float* d = copies[i]) {
                        _mm256_storeu_ps(d + x, v0);
                        _mm256_storeu_ps(d + x + 8, v1);
                        _mm256_storeu_ps(d + x + 16, v2);
                        _mm256_storeu_ps(d + x + 24, v3);
                    }
                    // (min(v, l) is l on ties and for NaN v, as the loop below)
                    l0 = _mm256_min_ps(v0, l0), l1 = _mm256_min_ps(v1, l1), l2 = _mm256_min_ps(v2, l2), l3 = _mm256_min_ps(v3, l3);
                    h0 = _mm256_max_ps(v0, h0), h1 = _mm256_max_ps(v1, h1), h2 = _mm256_max_ps(v2, h2), h3 = _mm256_max_ps(v3, h3);
                    nan = _mm256_or_ps(nan, _mm256_or_ps(_mm256_cmp_ps(v0, v1, _CMP_UNORD_Q), _mm256_cmp_ps(v2, v3, _CMP_UNORD_Q)));
                }
                _mm256_storeu_ps(lo + x, l0), _mm256_storeu_ps(lo + x + 8, l1), _mm256_storeu_ps(lo + x + 16, l2), _mm256_storeu_ps(lo + x + 24, l3);
                _mm256_storeu_ps(hi + x, h0), _mm256_storeu_ps(hi + x + 8, h1), _mm256_storeu_ps(hi + x + 16, h2), _mm256_storeu_ps(hi + x + 24, h3);
                // (an infinity shows in the columns)
                const __m256 lows = _mm256_min_ps(_mm256_min_ps(l0, l1), _mm256_min_ps(l2, l3));
                const __m256 highs = _mm256_max_ps(_mm256_max_ps(h0, h1), _mm256_max_ps(h2, h3));
                nan = _mm256_or_ps(nan, _mm256_or_ps(_mm256_cmp_ps(lows, negInf, _CMP_EQ_OQ), _mm256_cmp_ps(highs, inf, _CMP_EQ_OQ)));
            }
            for (; x + 8 <= w; x += 8) {
                __m256 l = inf, h = negInf;
                for (int i = 0; i < n; ++i) {
                    const __m256 v = _mm256_loadu_ps(rows[i] + x);
                    if (float* d = copies[i]) _mm256_storeu_ps(d + x, v);
                    l = _mm256_min_ps(v, l), h = _mm256_max_ps(v, h);
                    nan = _mm256_or_ps(nan, _mm256_cmp_ps(v, v, _CMP_UNORD_Q));
                }
                _mm256_storeu_ps(lo + x, l), _mm256_storeu_ps(hi + x, h);
                nan = _mm256_or_ps(nan, _mm256_or_ps(_mm256_cmp_ps(l, negInf, _CMP_EQ_OQ), _mm256_cmp_ps(h, inf, _CMP_EQ_OQ)));
            }
            finite = _mm256_movemask_ps(nan) == 0;
#endif
            for (; x < w; ++x) {
                float l = kInf, h = -kInf;
                for (int i = 0; i < n; ++i) {
                    const float v = rows[i][x];
                    if (copies[i]) copies[i][x] = v;
                    l = v < l ? v : l;
                    h = v > h ? v : h;
                    finite &= v == v;
                }
                lo[x] = l, hi[x] = h;
                finite &= l != -kInf && h != kInf;
            }
            return finite;
        }
        static std::int64_t nonFinite(const float* v, std::int64_t from, std::int64_t to)
        {
            std::int64_t bad = 0;
            for (std::int64_t x = from; x < to; ++x) bad += !(std::fabs(v[x]) <= std::numeric_limits<float>::max());
            return bad;
        }

        /// Measures block [from, to) (at most two macrocells deep), each row once: its voxel-wise
        /// min/max goes into the columns of every (my, mz) cell pair holding the row (a row on a
        /// cell boundary belongs to both sides), then each column's x spans reduce to cells.
        /// src given: the rows are copied from there to dst as they are measured.
        void block(const storage::Index3& from, const storage::Index3& to, const float* src, std::int64_t srcY, std::int64_t srcZ,
                   float* dst, std::int64_t dstY, std::int64_t dstZ)
        {
            std::optional<pipeline::trace::ScopedSpan> span; // (a copy's time is its reader's)
            if (!src) span.emplace("measure", m_t.id, std::size_t((to[0] - from[0]) * (to[1] - from[1]) * (to[2] - from[2])) * 4);
            const storage::Index3& c = m_t.dataCount;
            const auto [x0, x1] = cellsMeeting(from[0], to[0], m_r.mx);
            const auto [y0, y1] = cellsMeeting(from[1], to[1], m_r.my);
            const auto [z0, z1] = cellsMeeting(from[2], to[2], m_r.mz);
            const int nx = x1 - x0 + 1, ny = y1 - y0 + 1, nz = z1 - z0 + 1;
            const std::size_t w = std::size_t(to[0] - from[0]);
            thread_local std::vector<float> columns, part;
            columns.resize(std::size_t(ny) * std::size_t(nz) * 2 * w);
            part.resize(std::size_t(nx) * std::size_t(ny) * std::size_t(nz) * 2);
            std::int64_t bad = 0;
            // Cell pair by cell pair, the rows of each pair's columns in registers (copied on
            // their first pair); a block holding a non-finite voxel is measured again below,
            // from dst, row by row with the exclusions and counts (rare: NaN-free data never).
            bool finite = true;
            for (int mz = z0; mz <= z1; ++mz)
                for (int my = y0; my <= y1; ++my) {
                    const float* rows[(kMacroCell + 1) * (kMacroCell + 1)];
                    float* copies[(kMacroCell + 1) * (kMacroCell + 1)];
                    int n = 0;
                    const std::int64_t za = std::max(from[2], std::int64_t(mz) * kMacroCell), zb = std::min(to[2] - 1, cellEnd(mz, c[2]));
                    const std::int64_t ya = std::max(from[1], std::int64_t(my) * kMacroCell), yb = std::min(to[1] - 1, cellEnd(my, c[1]));
                    for (std::int64_t z = za; z <= zb; ++z)
                        for (std::int64_t y = ya; y <= yb; ++y) {
                            float* d = dst + (z - from[2]) * dstZ + (y - from[1]) * dstY;
                            // A row on a cell boundary is copied with the pair before it.
                            const bool first = !(z == std::int64_t(mz) * kMacroCell && mz > 0) && !(y == std::int64_t(my) * kMacroCell && my > 0);
                            rows[n] = src ? src + (z - from[2]) * srcZ + (y - from[1]) * srcY : d;
                            copies[n++] = src && first ? d : nullptr;
                        }
                    float* lo = &columns[(std::size_t(mz - z0) * std::size_t(ny) + std::size_t(my - y0)) * 2 * w];
                    finite &= finiteColumns(rows, copies, n, w, lo, lo + w);
                }
            if (!finite) {
                for (std::size_t i = 0; i < columns.size(); i += 2 * w) {
                    std::fill(columns.begin() + std::ptrdiff_t(i), columns.begin() + std::ptrdiff_t(i + w), kInf);
                    std::fill(columns.begin() + std::ptrdiff_t(i + w), columns.begin() + std::ptrdiff_t(i + 2 * w), -kInf);
                }
                bad = measureRows(from, to, z0, ny, y0, w, columns, dst, dstY, dstZ);
            }
            for (int mz = z0; mz <= z1; ++mz)
                for (int my = y0; my <= y1; ++my) {
                    const float* lo = &columns[(std::size_t(mz - z0) * std::size_t(ny) + std::size_t(my - y0)) * 2 * w];
                    const float* hi = lo + w;
                    float* m = &part[2 * (std::size_t(mz - z0) * std::size_t(ny) + std::size_t(my - y0)) * std::size_t(nx)];
                    for (int mx = x0; mx <= x1; ++mx) {
                        const std::int64_t xa = std::max(from[0], std::int64_t(mx) * kMacroCell), xb = std::min(to[0] - 1, cellEnd(mx, c[0]));
                        float cl = kInf, ch = -kInf;
                        for (std::int64_t x = xa; x <= xb; ++x) {
                            cl = std::min(cl, lo[x - from[0]]);
                            ch = std::max(ch, hi[x - from[0]]);
                        }
                        m[2 * (mx - x0)] = cl;
                        m[2 * (mx - x0) + 1] = ch;
                    }
                }
            std::lock_guard<std::mutex> lock(m_mutex);
            m_bad += bad;
            for (int mz = z0; mz <= z1; ++mz)
                for (int my = y0; my <= y1; ++my) {
                    const float* p = &part[2 * (std::size_t(mz - z0) * std::size_t(ny) + std::size_t(my - y0)) * std::size_t(nx)];
                    float* m = &m_r.macroLoHi[2 * ((std::size_t(mz) * std::size_t(m_r.my) + std::size_t(my)) * std::size_t(m_r.mx) + std::size_t(x0))];
                    for (int k = 0; k < nx; ++k) {
                        m[2 * k] = std::min(m[2 * k], p[2 * k]);
                        m[2 * k + 1] = std::max(m[2 * k + 1], p[2 * k + 1]);
                    }
                }
        }
        /// The columns of block [from, to) (cells from z0, y0; ny of them along y) from dst, row by
        /// row, each voxel tested: non-finite voxels are left out of the ranges and, in the owned
        /// box at level 0, counted (returned).
        std::int64_t measureRows(const storage::Index3& from, const storage::Index3& to, int z0, int ny, int y0, std::size_t w,
                                 std::vector<float>& columns, const float* dst, std::int64_t dstY, std::int64_t dstZ) const
        {
            const bool countBad = m_t.level == 0;
            const std::int64_t ownX0 = std::max(m_own0[0], from[0]), ownX1 = std::max(ownX0, std::min(m_own1[0], to[0]));
            std::int64_t bad = 0;
            // The cells of an axis holding voxel v: v / M and, on a boundary, the one before.
            const auto cellsOf = [](std::int64_t v, int cells, int first, int (&out)[2]) {
                int n = 0;
                const int m = int(v / kMacroCell);
                if (m < cells) out[n++] = m - first;
                if (v % kMacroCell == 0 && m > 0) out[n++] = m - 1 - first;
                return n;
            };
            for (std::int64_t z = from[2]; z < to[2]; ++z) {
                int zc[2];
                const int nzc = cellsOf(z, m_r.mz, z0, zc);
                for (std::int64_t y = from[1]; y < to[1]; ++y) {
                    int yc[2];
                    const int nyc = cellsOf(y, m_r.my, y0, yc);
                    const float* d = dst + (z - from[2]) * dstZ + (y - from[1]) * dstY;
                    std::int64_t rowBad = 0;
                    for (int i = 0; i < nzc; ++i)
                        for (int j = 0; j < nyc; ++j) {
                            float* lo = &columns[(std::size_t(zc[i]) * std::size_t(ny) + std::size_t(yc[j])) * 2 * w];
                            rowBad = row(d, w, lo, lo + w);
                        }
                    // Non-finite voxels of the owned box only (bricks sharing an apron count each once).
                    if (countBad && rowBad > 0 && y >= m_own0[1] && y < m_own1[1] && z >= m_own0[2] && z < m_own1[2])
                        bad += rowBad - nonFinite(d, 0, ownX0 - from[0]) - nonFinite(d, ownX1 - from[0], to[0] - from[0]);
                }
            }
            return bad;
        }

        static int cellCount(std::int64_t n) { return int(std::max<std::int64_t>(1, (n - 1 + kMacroCell - 1) / kMacroCell)); }
        /// Last voxel of macrocell m along an axis of n voxels (measure()'s spans).
        static std::int64_t cellEnd(int m, std::int64_t n) { return std::min<std::int64_t>(std::int64_t(m) * kMacroCell + kMacroCell, n - 1); }
        /// The macrocells whose voxels meet [f, t): from the one ending at f or after, to the one holding t - 1.
        static std::pair<int, int> cellsMeeting(std::int64_t f, std::int64_t t, int cells)
        {
            return {f >= 1 ? int((f - 1) / kMacroCell) : 0, std::min(cells - 1, int((t - 1) / kMacroCell))};
        }

        const BrickTask& m_t;
        const float* m_base;
        long m_strideY, m_strideZ;
        BrickRange& m_r;
        std::int64_t m_own0[3] = {0, 0, 0}, m_own1[3] = {0, 0, 0};
        std::mutex m_mutex;
        std::int64_t m_bad = 0;
    };

    std::vector<const storage::VolumeSource*> m_levels;
    const std::vector<BrickTask>& m_bricks;
    std::vector<std::vector<BrickRange>>& m_ranges;
    std::size_t m_next = 0;
    std::atomic<std::size_t> m_bytesRead{0};
    std::atomic<std::int64_t> m_occluded{0};
    std::atomic<std::int64_t> m_cacheHits{0};
    std::atomic<std::int64_t> m_nonFinite{0};
    const FrameContext* m_occlusion = nullptr;
    storage::ProgressBar* m_progress = nullptr;
    float m_valueScale = 1.0f;
    BrickCache& m_cache;
};


struct MapperCounters {
    std::atomic<std::int64_t> samples{0};
    std::atomic<std::int64_t> bricksCast{0};
    std::atomic<std::int64_t> bricksEmpty{0};
};

/// Level-0 index -> level-k data space (see hd::ScaledView).
inline void levelTransform(int level, hd::Vec3f& scale, hd::Vec3f& offset)
{
    const float f = std::ldexp(1.0f, -level);
    scale = {f, f, f};
    const float o = -0.5f * (1.0f - f);
    offset = {o, o, o};
}

inline hd::BrickView brickView(const BrickTask& t, const BrickSlot& s)
{
    return {s.base, int(t.dataCount[0]), int(t.dataCount[1]), int(t.dataCount[2]), s.strideY, s.strideZ,
            {float(t.dataLo[0]), float(t.dataLo[1]), float(t.dataLo[2])}};
}

/// What a brick's rays are cast through: its owned box and screen footprint, or the part of
/// the box that clippedBox leaves and that part's footprint.
struct BrickArea {
    hd::BrickBox<float> box;
    int px0, py0, px1, py1;

    static BrickArea of(const BrickTask& t) { return {t.box<float>(), t.px0, t.py0, t.px1, t.py1}; }
};

/// Cuts area (a level-0 brick's, macrocells known) to its occupied macrocells (clippedBox)
/// and the footprint to that part's (with ctx.camera). False when no pixel is left.
inline bool cutToOccupied(const FrameContext& ctx, const BrickRange& range, const hd::Vec3f& dataLo, BrickArea& area)
{
    const hd::BrickBox<float> cut = clippedBox(area.box, range, dataLo);
    area.box = cut;
    if (!ctx.camera || !ctx.geometry) return true;
    const VolumeGeometry& g = *ctx.geometry;
    hd::Vec3d lo, hi;
    for (int a = 0; a < 3; ++a) {
        const std::size_t ua = std::size_t(a);
        lo[a] = g.origin[ua] + double(cut.lo[a]) * g.spacing[ua];
        hi[a] = g.origin[ua] + double(cut.hi[a]) * g.spacing[ua];
    }
    int px0, py0, px1, py1;
    screenFootprint(*ctx.camera, lo, hi, px0, py0, px1, py1);
    area.px0 = std::max(area.px0, px0), area.px1 = std::min(area.px1, px1);
    area.py0 = std::max(area.py0, py0), area.py1 = std::min(area.py1, py1);
    return area.px0 < area.px1 && area.py0 < area.py1;
}

/// Emission-absorption ray casting of one brick into one fragment per covered pixel.
///
/// Early termination: a ray stops inside a brick once the brick's own transmittance falls to
/// 1 - ert; the fragment is flagged (kTerminated) and its pixel remembers where. The reducer
/// composites a pixel front to back only up to its first flagged fragment, so everything
/// behind it is dropped whether or not it was cast: the image does not depend on timing.
/// Bricks behind a remembered termination skip that pixel, which is then pure saving.
/// What is dropped lies behind a fragment of opacity >= ert: the error is below 1 - ert
/// (none at ert = 1).
///
/// With ctx.frontT (--ert-scope ray), a ray also counts the opacity in front of the brick, as
/// a renderer marching whole rays does: per pixel, the fragments finished so far on this rank
/// multiply into one transmittance, with the end of the furthest. A brick whose first segment
/// lies at or past that end has all of them in front of it, and their transmittance is at
/// least that of everything in front (fragments not finished yet only lower it): the ray
/// starts there and stops once the product falls to 1 - ert. The march runs on the product
/// (acc starts at it instead of 1; every step is linear in it) and the fragment is divided
/// back out. The bound on what is dropped is the same; which fragments are finished when a
/// brick starts depends on timing and on the bricks a rank holds, so the image may vary
/// within it (at ert = 1 nothing changes). Bricks are handed out in visibility order
/// (frame_plan), so the bricks in front have mostly finished.
class DvrMapper {
public:
    using Value = hd::DvrFragment;

    /// ctx.opaqueU must hold width * height entries, all +inf at the start of the frame.
    DvrMapper(const FrameContext& ctx, MapperCounters& counters)
        : m_ctx(ctx), m_counters(counters), m_opaqueU(ctx.opaqueU), m_frontT(ctx.frontT), m_packetTable(ctx.tf)
    {
        VX_CHECK(m_opaqueU != nullptr);
    }

    std::size_t maxValues(const BrickTask& t) const { return std::size_t(t.footprintPixels()); }

    void map(const BrickTask& t, const BrickSlot& slot, pipeline::Emitter<Value>& out)
    {
        if (slot.occluded) return;
        if (!slot.anyFinite || (m_ctx.skipEmpty && !m_ctx.anyOpacity(slot.lo, slot.hi))) {
            m_counters.bricksEmpty.fetch_add(1, std::memory_order_relaxed);
            return;
        }
        m_counters.bricksCast.fetch_add(1, std::memory_order_relaxed);
        const hd::BrickView view = brickView(t, slot);
        // The transfer function decides which macrocells are empty (worked out once a brick:
        // the flags and their reach were 1-2% of a resident frame). Pre-integrated segments
        // read values up to half a step outside their macrocell: no macrocell skipping then
        // (see hd::marchDvrPreintegrated); whole bricks still are.
        BrickRange& range = *slot.range;
        const bool skipping = m_ctx.skipEmpty && m_ctx.preint.rgba == nullptr;
        if (skipping) knowCells(m_ctx, range, true);
        const bool cellSkip = skipping && range.emptyCellCount > 0;
        hd::MacroCells cells{cellSkip ? range.emptyCells.data() : nullptr, range.mx, range.my, range.mz, kMacroCell, view.lo};
        if (cellSkip) cells.reach = range.cellReach.data();
        if (t.level == 0) {
            BrickArea area = BrickArea::of(t);
            if (cellSkip && !cutToOccupied(m_ctx, range, view.lo, area)) return;
            cast(t, area, view, cells, out);
            return;
        }
        hd::ScaledView scaled{view, {}, {}, {}};
        levelTransform(t.level, scaled.scale, scaled.offset);
        scaled.extent = {float(t.levelDims[0] - 1), float(t.levelDims[1] - 1), float(t.levelDims[2] - 1)};
        cells.scale = scaled.scale;
        cells.offset = scaled.offset;
        cast(t, BrickArea::of(t), scaled, cells, out);
    }

private:
    template <class Sampler>
    void cast(const BrickTask& t, const BrickArea& area, const Sampler& view, const hd::MacroCells& cells, pipeline::Emitter<Value>& out)
    {
        const hd::BrickBox<float>& box = area.box;
        const FrameContext& c = m_ctx;
        // Half a step of margin keeps the cheap depth test conservative under rounding.
        const float nearT = float(t.nearT) - 0.5f * c.grid.dt;
        bool packets = false;
#if defined(VX_HAVE_DVR_PACKET)
        // The packet loop assumes one grid for all lanes and the midpoint rule: --jitter and
        // --preintegrate take the scalar march (hd::marchDvr / marchDvrPreintegrated).
        if constexpr (std::is_same_v<Sampler, hd::BrickView>)
            packets = c.packets && !c.jitter && c.preint.rgba == nullptr && packetFits(view);
#endif
        const bool preintegrated = c.preint.rgba != nullptr;
        [[maybe_unused]] const int lanesWide = packets ? packetLanes() : 0; // 16: marchJobs16
        [[maybe_unused]] const bool prefetchRows = t.raysPerColumn() < kPrefetchRaysPerColumn;
        tbb::parallel_for(tbb::blocked_range2d<int>(area.py0, area.py1, 8, area.px0, area.px1, 32), [&](const tbb::blocked_range2d<int>& r) {
            std::array<Value, 256> local;
            std::size_t count = 0;
            long samples = 0;
            // The tile's rays in chunks: set up (and the first segment) per pixel, then the
            // interior segments of all of them at once (packets of consecutive jobs, so that
            // pixels with nothing to march take no lane), then the last segment and the
            // fragment per pixel.
            struct Pixel {
                const hd::RaySetup<float>* ray; // nullptr: nothing to emit
                std::uint32_t key;
                int a, b, n, job; // job: index in jobs, -1 if none
                float front;      // transmittance in front the march starts from (frontT; else 1)
                hd::SegmentGrid<float> grid;
                PacketLane lane;
            };
            constexpr int kChunk = PacketJobs::kCapacity;
            std::array<Pixel, kChunk> pixels;
            int pixelCount = 0;
            PacketJobs jobs; // about 19 KB; only count is initialized
            const auto flush = [&] {
                if (jobs.count) {
#if defined(VX_HAVE_DVR_PACKET)
                    if constexpr (std::is_same_v<Sampler, hd::BrickView>) {
#  if defined(VX_HAVE_DVR_PACKET16)
                        if (lanesWide == 16) {
                            samples += marchJobs16(jobs, c.grid, view, c.tf, m_packetTable.data(), c.stopT, cells, prefetchRows);
                        } else
#  endif
                        {
                            PacketLane lanes[8];
                            for (int j0 = 0; j0 < jobs.count; j0 += 8) {
                                const int n = std::min(8, jobs.count - j0);
                                for (int l = 0; l < n; ++l) {
                                    const int j = j0 + l;
                                    lanes[l] = PacketLane{jobs.ray[j], jobs.next[j], jobs.last[j], -1,
                                                          {jobs.acc[0][j], jobs.acc[1][j], jobs.acc[2][j], jobs.acc[3][j]}};
                                }
                                samples += marchPacket(lanes, n, c.grid, view, c.tf, m_packetTable.data(), c.stopT, cells);
                                for (int l = 0; l < n; ++l) {
                                    const int j = j0 + l;
                                    jobs.next[j] = lanes[l].next, jobs.stopped[j] = lanes[l].stopped;
                                    for (int k = 0; k < 4; ++k) jobs.acc[k][j] = lanes[l].acc[k];
                                }
                            }
                        }
                    }
#endif
                    for (int p = 0; p < pixelCount; ++p) {
                        Pixel& px = pixels[p];
                        if (px.job < 0) continue;
                        const int j = px.job;
                        px.lane.next = jobs.next[j];
                        px.lane.stopped = jobs.stopped[j];
                        for (int k = 0; k < 4; ++k) px.lane.acc[k] = jobs.acc[k][j];
                    }
                    jobs.count = 0;
                }
                for (int p = 0; p < pixelCount; ++p) {
                    Pixel& px = pixels[p];
                    PacketLane& lane = px.lane;
                    if (!px.ray) continue;
                    if (packets) {
                        const int i = lane.next, n = px.n;
                        if (lane.stopped < 0 && i <= px.b && i == n - 1 && i > 0) {
                            ++samples;
                            if (hd::dvrEndSegment(*px.ray, c.grid, n, i, view, c.tf, c.invUnit, c.stopT, lane.acc)) lane.stopped = i;
                        }
                    }
                    const std::uint32_t key = px.key;
                    // The fragment's own color and transmittance (exact when front = 1).
                    const float inv = 1.0f / px.front;
                    const float tFrag = lane.acc[3] * inv;
                    if (m_frontT && lane.stopped < 0 && tFrag < 1.0f && carry(px, tFrag)) lane.stopped = px.b;
                    if (lane.stopped >= 0) {
                        const int n = px.n;
                        const hd::SegmentGrid<float>& grid = px.grid;
                        const float u = 0.5f * (grid.start(lane.stopped) + grid.end(lane.stopped, n, px.ray->length));
                        // A plain store, not a compare-exchange loop (a locked instruction per
                        // stopped ray): a race with another brick may keep the larger of two
                        // values, which culls less but still only what lies behind a
                        // terminated fragment, so the image is the same.
                        std::atomic<float>& opaque = m_opaqueU[key];
                        if (u < opaque.load(std::memory_order_relaxed)) opaque.store(u, std::memory_order_relaxed);
                    }
                    if (!(tFrag < 1.0f)) continue; // nothing absorbed: no fragment
                    const std::uint32_t seq = std::uint32_t(px.a) | (lane.stopped >= 0 ? kTerminated : 0u);
                    local[count++] = Value{key, seq, lane.acc[0] * inv, lane.acc[1] * inv, lane.acc[2] * inv, 1.0f - tFrag};
                    if (count == local.size()) {
                        out.emit(std::span<const Value>(local.data(), count));
                        count = 0;
                    }
                }
                pixelCount = 0;
            };
            // A ray the brick takes, segments [a, b] of n.
            const auto addPixel = [&](std::uint32_t key, const hd::RaySetup<float>& ray, const hd::SegmentGrid<float>& grid, int n,
                                      int a, int b) {
                float front = 1.0f;
                if (m_frontT) {
                    const std::uint64_t s = m_frontT[key].load(std::memory_order_relaxed);
                    if (std::uint32_t(s >> 32) <= std::uint32_t(a)) front = std::bit_cast<float>(std::uint32_t(s));
                    if (front <= c.stopT) return; // opaque in front: what is left is below 1 - ert
                }
                Pixel& px = pixels[pixelCount++];
                px.ray = &ray;
                px.key = key;
                px.a = a, px.b = b, px.n = n, px.job = -1;
                px.front = front;
                px.grid = grid;
                PacketLane& lane = px.lane;
                lane = PacketLane{};
                lane.ray = &ray;
                lane.acc[3] = front;
                if (preintegrated) {
                    lane.stopped = hd::marchDvrPreintegrated(ray, grid, n, a, b, view, c.tf, c.preint, c.invUnit, c.stopT,
                                                             lane.acc, samples);
                } else if (!packets) {
                    lane.stopped = hd::marchDvr(ray, grid, n, a, b, view, c.tf, c.invUnit, c.stopT, lane.acc, samples, &cells);
                } else {
                    // hd::marchDvr in three parts: first segment (unless a whole step:
                    // interior then), interior (packets), last.
                    lane.next = a;
                    if (a == 0 && !grid.fullFirstSegment(n)) {
                        ++samples;
                        if (hd::dvrEndSegment(ray, c.grid, n, 0, view, c.tf, c.invUnit, c.stopT, lane.acc)) lane.stopped = 0;
                        lane.next = 1;
                    }
                    lane.last = std::min(b, n - 2);
                    if (lane.stopped < 0 && lane.next <= lane.last) {
                        px.job = jobs.count;
                        jobs.add(ray, lane.next, lane.last, lane.acc);
                    }
                }
                if (pixelCount == kChunk) flush();
            };
            // The set-up of one pixel (setupRow16 does the same for sixteen).
            const auto scalarPixel = [&](int x, int y) {
                const std::uint32_t key = std::uint32_t(y) * std::uint32_t(c.width) + std::uint32_t(x);
                const hd::RaySetup<float>& ray = c.rays[key];
                if (!(ray.length > 0)) return;
                const float stopU = m_opaqueU[key].load(std::memory_order_relaxed);
                if (ray.tEnter + stopU < nearT) return; // the whole brick is behind an opaque fragment
                const hd::SegmentGrid<float> grid = c.gridAt(x, y);
                const int n = grid.count(ray.length);
                const auto mid = [&](int i) { return 0.5f * (grid.start(i) + grid.end(i, n, ray.length)); };
                int a, b;
                if (!hd::ownedRange(box, ray, grid, n, mid, a, b)) return;
                if (stopU < mid(a)) return; // starts behind a fragment that reached ert
                addPixel(key, ray, grid, n, a, b);
            };
            [[maybe_unused]] const bool wideSetup = lanesWide == 16;
            for (int y = r.rows().begin(); y != r.rows().end(); ++y) {
#if defined(VX_HAVE_DVR_PACKET16)
                if (wideSetup) {
                    // The rays of a brick's footprint are cold (14 MB of them at 512 x 512):
                    // the next row's are fetched while this one is set up.
                    if (y + 1 != r.rows().end()) {
                        const std::uint32_t k1 = std::uint32_t(y + 1) * std::uint32_t(c.width);
                        const char* p0 = reinterpret_cast<const char*>(&c.rays[k1 + r.cols().begin()]);
                        const char* p1 = reinterpret_cast<const char*>(&c.rays[k1 + r.cols().end() - 1] + 1);
                        for (const char* p = p0; p < p1; p += 64) __builtin_prefetch(p);
                        __builtin_prefetch(m_opaqueU + k1 + r.cols().begin());
                        __builtin_prefetch(m_opaqueU + k1 + r.cols().end() - 1);
                    }
                    RowSetup16 row;
                    for (int x0 = r.cols().begin(); x0 < r.cols().end(); x0 += 16) {
                        const std::uint32_t key0 = std::uint32_t(y) * std::uint32_t(c.width) + std::uint32_t(x0);
                        setupRow16(&c.rays[key0], m_opaqueU + key0, std::min(16, r.cols().end() - x0), nearT, box, c.grid, row);
                        for (std::uint32_t bits = row.take | row.scalar; bits; bits &= bits - 1) {
                            const int l = std::countr_zero(bits);
                            if ((row.scalar >> l) & 1u)
                                scalarPixel(x0 + l, y);
                            else
                                addPixel(key0 + std::uint32_t(l), c.rays[key0 + l], c.grid, row.n[l], row.a[l], row.b[l]);
                        }
                    }
                    continue;
                }
#endif
                for (int x = r.cols().begin(); x < r.cols().end(); ++x) scalarPixel(x, y);
            }
            flush();
            out.emit(std::span<const Value>(local.data(), count));
            m_counters.samples.fetch_add(samples, std::memory_order_relaxed);
        });
    }

    /// Multiplies a finished fragment (segments [px.a, px.b], transmittance tFrag) into its
    /// pixel's frontT. Returns true when every fragment in the product lay in front of it and
    /// the product fell to 1 - ert: the ray is terminated there, as if it had stopped itself.
    template <class Pixel>
    bool carry(const Pixel& px, float tFrag) const noexcept
    {
        std::atomic<std::uint64_t>& state = m_frontT[px.key];
        std::uint64_t cur = state.load(std::memory_order_relaxed);
        for (;;) {
            const std::uint32_t end = std::uint32_t(cur >> 32);
            const float t = std::bit_cast<float>(std::uint32_t(cur)) * tFrag;
            const std::uint32_t last = std::uint32_t(px.b) + 1;
            if (state.compare_exchange_weak(cur, packFront(std::max(end, last), t), std::memory_order_relaxed))
                return end <= std::uint32_t(px.a) && t <= m_ctx.stopT;
        }
    }

    const FrameContext& m_ctx;
    MapperCounters& m_counters;
    std::atomic<float>* m_opaqueU; ///< FrameContext::opaqueU
    std::atomic<std::uint64_t>* m_frontT; ///< FrameContext::frontT (nullptr: per fragment)
    PacketTable m_packetTable;     ///< ctx.tf for the packet loop
};

/// Premultiplied RGBA of one pixel.
struct PixelRgba {
    float r = 0, g = 0, b = 0, a = 0;
};

/// Front-to-back "over" of a pixel's fragments, ordered by their first segment index, up to
/// and including the first fragment in which the ray terminated.
struct OverReducer {
    using Result = PixelRgba;
    static constexpr bool kOrdered = true;
    bool before(const hd::DvrFragment& x, const hd::DvrFragment& y) const noexcept
    {
        return (x.seq & ~kTerminated) < (y.seq & ~kTerminated);
    }
    Result identity() const noexcept { return {}; }
    void reduce(pipeline::Key, std::span<hd::DvrFragment> fs, Result& out) const noexcept
    {
        float r = 0, g = 0, b = 0, t = 1;
        for (const hd::DvrFragment& f : fs) {
            r += t * f.r;
            g += t * f.g;
            b += t * f.b;
            t *= 1.0f - f.a;
            if (f.seq & kTerminated) break;
        }
        out = {r, g, b, 1.0f - t};
    }
};

/// Maximum intensity projection: the largest sample of each brick's part of the ray.
class MipMapper {
public:
    using Value = hd::MipFragment;

    MipMapper(const FrameContext& ctx, MapperCounters& counters) : m_ctx(ctx), m_counters(counters) {}

    std::size_t maxValues(const BrickTask& t) const { return std::size_t(t.footprintPixels()); }

    void map(const BrickTask& t, const BrickSlot& slot, pipeline::Emitter<Value>& out)
    {
        if (!slot.anyFinite) {
            m_counters.bricksEmpty.fetch_add(1, std::memory_order_relaxed);
            return;
        }
        m_counters.bricksCast.fetch_add(1, std::memory_order_relaxed);
        const hd::BrickView view = brickView(t, slot);
        if (t.level == 0) {
            cast(t, view, out);
            return;
        }
        hd::ScaledView scaled{view, {}, {}, {}};
        levelTransform(t.level, scaled.scale, scaled.offset);
        scaled.extent = {float(t.levelDims[0] - 1), float(t.levelDims[1] - 1), float(t.levelDims[2] - 1)};
        cast(t, scaled, out);
    }

private:
    template <class Sampler>
    void cast(const BrickTask& t, const Sampler& view, pipeline::Emitter<Value>& out)
    {
        const hd::BrickBox<float> box = t.box<float>();
        const FrameContext& c = m_ctx;
        tbb::parallel_for(tbb::blocked_range2d<int>(t.py0, t.py1, 8, t.px0, t.px1, 32), [&](const tbb::blocked_range2d<int>& r) {
            std::array<Value, 256> local;
            std::size_t count = 0;
            std::int64_t samples = 0;
            for (int y = r.rows().begin(); y != r.rows().end(); ++y)
                for (int x = r.cols().begin(); x != r.cols().end(); ++x) {
                    const std::uint32_t key = std::uint32_t(y) * std::uint32_t(c.width) + std::uint32_t(x);
                    const hd::RaySetup<float>& ray = c.rays[key];
                    if (!(ray.length > 0)) continue;
                    // Points: the segment boundaries 0, first, first + dt, ..., and the exit L.
                    const hd::SegmentGrid<float> grid = c.gridAt(x, y);
                    const int n = grid.count(ray.length);
                    const auto point = [&](int i) { return i >= n ? ray.length : grid.start(i); };
                    int a, b;
                    if (!hd::ownedRange(box, ray, grid, n + 1, point, a, b)) continue;
                    float best = 0;
                    samples += b - a + 1;
                    if (!hd::marchMip(ray, a, b, view, point, best)) continue;
                    local[count++] = Value{key, best};
                    if (count == local.size()) {
                        out.emit(std::span<const Value>(local.data(), count));
                        count = 0;
                    }
                }
            out.emit(std::span<const Value>(local.data(), count));
            m_counters.samples.fetch_add(samples, std::memory_order_relaxed);
        });
    }

    const FrameContext& m_ctx;
    MapperCounters& m_counters;
};

struct PixelMax {
    float value = 0;
    std::uint32_t hit = 0;
};

struct MaxReducer {
    using Result = PixelMax;
    Result identity() const noexcept { return {}; }
    void reduce(pipeline::Key, std::span<hd::MipFragment> fs, Result& out) const noexcept
    {
        float best = fs.front().value;
        for (const hd::MipFragment& f : fs) best = std::max(best, f.value);
        out = {best, 1};
    }
};

} // namespace vx::stages
