/// @file stages/gpu_stage.hpp
/// @brief The CUDA backend's parts for pipeline::MapReduce: a source whose items are batches
///        of front-to-back bricks (resident ones pinned in the GPU atlas, the others read,
///        assembled and packed into pinned staging) and an asynchronous mapper that hands a
///        batch to gpu::Caster. Host compilers only: no CUDA type appears here.
///
/// The same reducer as the CPU backend (the technique's, stages::TechniqueReducer) composites
/// what comes back, unless the caster reduces on the device (--reduce-on gpu), when nothing
/// comes back and Caster::finishFrame() delivers the image.
#pragma once

#include <atomic>
#include <algorithm>
#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <vector>

#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>
#include <tbb/task_group.h>

#include "gpu/caster.hpp"
#include "pipeline/mapreduce.hpp"
#include "stages/brick_source.hpp"
#include "stages/frame_context.hpp"
#include "stages/macrocells.hpp"
#include "stages/technique.hpp"

namespace vx::stages {

/// A run [first, first + count) of the frame plan's bricks.
struct GpuBatchItem {
    std::size_t first = 0, count = 0;
};

struct GpuBatchSlot {
    std::unique_ptr<gpu::BatchResources> resources; ///< made on first use, then reused
    std::vector<gpu::BrickDesc> bricks;             ///< what survives emptiness tests
    std::vector<unsigned char> cellFlags;
    std::vector<BrickSlot> host;                    ///< assembled bricks to upload
    std::vector<std::int64_t> unused;               ///< resident bricks found empty: unpinned at once
    std::vector<unsigned char> occluded;            ///< per batch brick: not resident and behind stopped rays: unread
    std::vector<std::int64_t> stagingAt;            ///< per batch brick: its offset in staging (floats), -1: none
};

class GpuBrickSource {
public:
    using Item = GpuBatchItem;
    using Slot = GpuBatchSlot;

    /// resident must hold bricks.size() flags (written by next(), read by load()). readAhead:
    /// bricks whose chunks are decoded ahead of the batch handed out (nullopt: as many as the
    /// threads, within a quarter of the chunk cache; 0: none).
    GpuBrickSource(BrickSource& host, const std::vector<BrickTask>& bricks, std::vector<std::vector<BrickRange>>& ranges,
                   gpu::Caster& caster, const FrameContext& ctx, const Technique& technique, std::int64_t bricksTotal,
                   std::vector<unsigned char>& resident, MapperCounters& counters, std::optional<std::size_t> readAhead)
        : m_host(host), m_bricks(bricks), m_ranges(ranges), m_caster(caster), m_ctx(ctx), m_technique(technique),
          m_traits(traitsOf(technique)),
          m_bricksTotal(bricksTotal), m_resident(resident), m_counters(counters)
    {
        VX_CHECK(resident.size() == bricks.size());
        // Bricks read ahead of the batch handed out, their chunks decoded meanwhile: about a
        // brick per thread, as far as a quarter of the chunk cache holds them, so threads that
        // would wait for the next batch decode instead. Only batches handed out pin their
        // bricks, so pins stay within the atlas as the caster sized it.
        const std::size_t threads = std::size_t(std::max(1, tbb::this_task_arena::max_concurrency()));
        m_ahead = threads;
        if (!bricks.empty()) {
            const storage::Index3& c = bricks.front().dataCount;
            const std::size_t brickBytes = std::size_t(c[0] * c[1] * c[2]) * sizeof(float);
            m_ahead = std::min(m_ahead, host.prefetchRoom(bricks.front().level) / std::max<std::size_t>(brickBytes, 1));
        }
        if (readAhead) m_ahead = *readAhead;
    }

    ~GpuBrickSource()
    {
        m_prefetch.cancel(); // a failed frame leaves prefetches of bricks nobody will read
        m_prefetch.wait();
    }
    GpuBrickSource(const GpuBrickSource&) = delete;
    GpuBrickSource& operator=(const GpuBrickSource&) = delete;

    std::int64_t keyOf(const BrickTask& t) const { return std::int64_t(t.level) * m_bricksTotal + t.id; }

    /// Occlusion culling for terminating techniques (the CPU backend's, with the device's stop
    /// distances): a brick to upload that lies behind the stopped rays of its whole footprint
    /// is not read.
    void setOcclusion(bool on) noexcept { m_occlusion = on; }
    std::int64_t occludedBricks() const noexcept { return m_occluded.load(); }

    /// Serial: the next batch in plan order; starts decoding the chunks of the bricks after it.
    bool next(Item& item)
    {
        if (!form(item)) return false;
        prefetchUpTo(std::min(m_bricks.size(), m_next + m_ahead));
        return true;
    }

private:
    /// Serial: pins resident bricks so that nothing evicts them before their batch is done.
    bool form(Item& item)
    {
        if (m_next == m_bricks.size()) return false;
        item.first = m_next;
        int uploads = 0;
        const std::size_t most = std::size_t(m_caster.maxBricksPerBatch());
        while (m_next < m_bricks.size() && m_next - item.first < most) {
            const bool resident = m_caster.acquire(keyOf(m_bricks[m_next]));
            if (!resident && uploads == m_caster.maxUploadsPerBatch()) break;
            m_resident[m_next] = resident;
            uploads += !resident;
            ++m_next;
        }
        item.count = m_next - item.first;
        return true;
    }

    /// Decodes the chunks of the bricks before `end` not prefetched yet, unless the atlas holds
    /// them or they are occluded as of now.
    void prefetchUpTo(std::size_t end)
    {
        float* stops = m_occlusion ? m_caster.stopDistances() : nullptr;
        for (std::size_t i = std::max(m_prefetched, m_next); i < end; ++i) {
            const BrickTask& t = m_bricks[i];
            // (nothing to decode for a brick on the GPU, held by the host's brick cache or
            // behind stopped rays)
            if (m_caster.holds(keyOf(t)) || m_host.cached(t) || (stops && occluded(t, stops))) continue;
            m_prefetch.run([this, i] { m_host.prefetch(m_bricks[i]); });
        }
        m_prefetched = std::max(m_prefetched, end);
    }

public:
    void load(const Item& item, Slot& slot)
    {
        if (!slot.resources) slot.resources = m_caster.newBatch();
        slot.bricks.clear();
        slot.cellFlags.clear();
        slot.unused.clear();
        slot.occluded.assign(item.count, 0);
        try {
            // Read and assemble what is not on the GPU (or whose ranges are not known yet),
            // unless it is occluded. (Resident bricks cost no read: the kernel drops their rays.)
            float* stops = m_occlusion ? m_caster.stopDistances() : nullptr;
            std::vector<std::size_t> reads;
            for (std::size_t i = item.first; i < item.first + item.count; ++i) {
                const BrickTask& t = m_bricks[i];
                if (!m_resident[i] && stops && occluded(t, stops)) {
                    slot.occluded[i - item.first] = 1;
                    m_occluded.fetch_add(1, std::memory_order_relaxed);
                    continue;
                }
                if (!m_resident[i] || !m_ranges[std::size_t(t.level)][std::size_t(t.id)].known) reads.push_back(i);
            }
            if (slot.host.size() < reads.size()) slot.host.resize(reads.size());
            // Staging offsets fixed before the reads, so that each brick is assembled in place
            // by its own task, in parallel (packing after the reads, brick after brick, held the
            // batch and its pipeline slot for another copy of every brick). A brick found empty
            // leaves its room unused.
            slot.stagingAt.assign(item.count, -1);
            std::size_t floats = 0;
            for (std::size_t i = item.first; i < item.first + item.count; ++i)
                if (!m_resident[i] && !slot.occluded[i - item.first]) {
                    slot.stagingAt[i - item.first] = std::int64_t(floats);
                    floats += gpu::stagingFloats(dimsOf(m_bricks[i]).data());
                }
            float* staging = floats ? slot.resources->staging(floats) : nullptr;
            // Isolated: a thread waiting for this batch's bricks takes only this batch's work
            // (its bricks and their chunks), never another batch's load, which would hold this
            // one back for as long as that whole load takes.
            tbb::this_task_arena::isolate([&] {
                tbb::parallel_for(std::size_t(0), reads.size(), [&](std::size_t r) {
                    const std::size_t i = reads[r];
                    const BrickTask& t = m_bricks[i];
                    BrickSlot& assembled = slot.host[r];
                    const auto dims = dimsOf(t);
                    // Bricks to upload are assembled in staging's layout, in place (a pack
                    // afterwards was another pass over each brick), unless the host brick
                    // cache keeps them: those are packed from there.
                    float* into = m_resident[i] ? nullptr : staging + slot.stagingAt[i - item.first];
                    const long px = dims[0] + 1, py = dims[1] + 1;
                    m_host.load(t, assembled, into, px, px * py);
                    if (m_resident[i] || isEmpty(m_ranges[std::size_t(t.level)][std::size_t(t.id)])) return;
                    pipeline::trace::ScopedSpan span("pack", t.id, gpu::stagingFloats(dims.data()) * sizeof(float));
                    if (assembled.base == into) gpu::padBrick(dims.data(), into);
                    else gpu::packBrick(assembled.base, assembled.strideY, assembled.strideZ, dims.data(), into);
                });
            });

            for (std::size_t i = item.first; i < item.first + item.count; ++i) {
                if (slot.occluded[i - item.first]) continue;
                const BrickTask& t = m_bricks[i];
                BrickRange& r = m_ranges[std::size_t(t.level)][std::size_t(t.id)];
                VX_CHECK(r.known);
                if (isEmpty(r)) {
                    m_counters.bricksEmpty.fetch_add(1, std::memory_order_relaxed);
                    if (m_resident[i]) slot.unused.push_back(keyOf(t));
                    continue;
                }
                m_counters.bricksCast.fetch_add(1, std::memory_order_relaxed);
                gpu::BrickDesc d = describe(t, r, slot.cellFlags);
                if (!m_resident[i]) d.stagingOffset = slot.stagingAt[i - item.first]; // packed above
                slot.bricks.push_back(d);
            }
        } catch (...) {
            // Nothing of this batch will be submitted: unpin what next() pinned.
            std::vector<std::int64_t> pinned;
            for (std::size_t i = item.first; i < item.first + item.count; ++i)
                if (m_resident[i]) pinned.push_back(keyOf(m_bricks[i]));
            m_caster.release(pinned);
            slot.bricks.clear();
            throw;
        }
        if (!slot.unused.empty()) m_caster.release(slot.unused);
    }

private:
    /// Nothing of the brick can show (castsNothing). Thread-safe (reads the ranges and the fixed table).
    bool isEmpty(const BrickRange& r) const { return castsNothing(m_technique, m_ctx, r.anyFinite, r.lo, r.hi); }

    /// Every ray of the footprint stopped in front of the brick (half a step of margin, as the
    /// kernel's per-pixel test, which then skips each of them).
    bool occluded(const BrickTask& t, float* stops) const
    {
        const float nearT = float(t.nearT) - 0.5f * m_ctx.grid.dt;
        for (int y = t.py0; y < t.py1; ++y)
            for (int x = t.px0; x < t.px1; ++x) {
                float& s = stops[std::size_t(y) * std::size_t(m_ctx.width) + std::size_t(x)];
                if (!(std::atomic_ref<float>(s).load(std::memory_order_relaxed) < nearT)) return false;
            }
        return true;
    }

    static std::array<int, 3> dimsOf(const BrickTask& t)
    {
        return {int(t.dataCount[0]), int(t.dataCount[1]), int(t.dataCount[2])};
    }

    gpu::BrickDesc describe(const BrickTask& t, BrickRange& r, std::vector<unsigned char>& flags) const
    {
        gpu::BrickDesc d;
        d.key = keyOf(t);
        const auto dims = dimsOf(t);
        for (int a = 0; a < 3; ++a) d.dims[a] = dims[std::size_t(a)];
        d.box = t.box<float>();
        d.dataLo = {float(t.dataLo[0]), float(t.dataLo[1]), float(t.dataLo[2])};
        d.level = t.level;
        if (t.level > 0) levelTransform(t.level, d.scale, d.offset);
        d.levelExtent = {float(t.levelDims[0] - 1), float(t.levelDims[1] - 1), float(t.levelDims[2] - 1)};
        d.px0 = t.px0, d.py0 = t.py0, d.px1 = t.px1, d.py1 = t.py1;
        d.nearT = float(t.nearT);
        if (r.anyFinite) d.valueLo = r.lo, d.valueHi = r.hi;
        // (pre-integrated segments reach into neighbouring cells: no macrocell skipping, as on the CPU)
        if (m_traits.opacitySkips && m_ctx.skipEmpty && m_ctx.preint.rgba == nullptr) {
            knowCells(m_ctx, r, false); // (as the CPU mappers; no reach: the kernel looks cell by cell)
            if (r.emptyCellCount > 0) { // else nothing to skip: the plain loop is faster
                flags.insert(flags.end(), r.emptyCells.begin(), r.emptyCells.end());
                d.cells[0] = r.mx, d.cells[1] = r.my, d.cells[2] = r.mz;
            }
        }
        return d;
    }

    BrickSource& m_host;
    const std::vector<BrickTask>& m_bricks;
    std::vector<std::vector<BrickRange>>& m_ranges;
    gpu::Caster& m_caster;
    const FrameContext& m_ctx;
    const Technique& m_technique;
    TechniqueTraits m_traits;
    std::int64_t m_bricksTotal;
    std::vector<unsigned char>& m_resident;
    MapperCounters& m_counters;
    std::size_t m_next = 0;
    std::size_t m_ahead = 0;      ///< bricks read ahead of the batch handed out
    std::size_t m_prefetched = 0; ///< bricks before this one were prefetched (or skipped)
    tbb::task_group m_prefetch;
    bool m_occlusion = false;
    std::atomic<std::int64_t> m_occluded{0};
};

/// Hands each batch to the caster; its fragments come back on the completion thread.
template <class V>
class GpuMapper {
public:
    using Value = V;

    /// perPixel: the most fragments one brick makes of one ray (the technique's kMaxFragments).
    GpuMapper(gpu::Caster& caster, const std::vector<BrickTask>& bricks, bool reduceOnGpu, int perPixel)
        : m_caster(caster), m_bricks(bricks), m_reduceOnGpu(reduceOnGpu), m_perPixel(std::size_t(perPixel))
    {
    }

    /// Every fragment comes back to the host unless the device reduces: one per footprint pixel at most.
    std::size_t maxValues(const GpuBatchItem& item) const
    {
        if (m_reduceOnGpu) return 0;
        std::size_t n = 0;
        for (std::size_t i = item.first; i < item.first + item.count; ++i) n += std::size_t(m_bricks[i].footprintPixels());
        return n * m_perPixel;
    }

    void mapAsync(const GpuBatchItem&, GpuBatchSlot& slot, pipeline::Emitter<V>& out, pipeline::AsyncDone done)
    {
        if (slot.bricks.empty()) {
            done(nullptr);
            return;
        }
        gpu::BatchCallbacks callbacks;
        callbacks.sink = [&out](const void* fragments, std::size_t count) {
            out.emit(std::span<const V>(static_cast<const V*>(fragments), count));
        };
        callbacks.done = std::move(done);
        m_caster.submit(*slot.resources, slot.bricks, slot.cellFlags, std::move(callbacks));
    }

private:
    gpu::Caster& m_caster;
    const std::vector<BrickTask>& m_bricks;
    bool m_reduceOnGpu;
    std::size_t m_perPixel;
};

} // namespace vx::stages
