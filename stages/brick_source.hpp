/// @file stages/brick_source.hpp
/// @brief The MapReduce chunk source of both backends: the frame plan's bricks in order, each
///        read from its level of detail and assembled (brick + apron, float32) into a slot or
///        the brick cache, its value ranges measured on the way. Host compilers only.
#pragma once

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <vector>

#include "gpu/hd/raycast.hpp"
#include "pipeline/trace.hpp"
#include "stages/brick_cache.hpp"
#include "stages/brick_ranges.hpp"
#include "stages/frame_context.hpp"
#include "stages/frame_plan.hpp"
#include "storage/progress.hpp"
#include "storage/volume.hpp"

namespace vx::stages {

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
    /// Occlusion culling (terminating techniques): with ctx given, a brick every ray of whose footprint already
    /// terminated in front of it is not read (its fragments would all be dropped by the
    /// reducer, so the image is the same).
    void setOcclusion(const FrameContext* ctx) noexcept { m_occlusion = ctx; }
    /// Multiplies every voxel by s (a power of two, so exactly) as it is assembled; the
    /// renderer sets it when the value span would overflow float arithmetic.
    void setValueScale(float s) noexcept { m_valueScale = s; }
    /// Counts each loaded (or occluded) brick's voxel bytes on a progress bar (long renders).
    void setProgress(storage::ProgressBar* bar) noexcept { m_progress = bar; }
    /// Called first in every load (the renderer's test faults, RenderOptions::testFault).
    void setBeforeLoad(std::function<void(const BrickTask&)> hook) { m_beforeLoad = std::move(hook); }

    void load(const Item& t, Slot& slot) { load(t, slot, nullptr, 0, 0); }

    /// As load(t, slot), assembling into `into` (rows intoY floats apart, slices intoZ) unless
    /// the brick cache keeps the brick: slot.base is then `into`.
    void load(const Item& t, Slot& slot, float* into, long intoY, long intoZ)
    {
        if (m_beforeLoad) m_beforeLoad(t);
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
            std::optional<BrickRangeSink> sink;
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
        if (!r.known) measureBrick(t, slot.base, slot.strideY, slot.strideZ, r); // (its own "measure" span)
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
    /// Whether the brick cache holds t (a load assembles nothing, so prefetching its chunks is waste).
    bool cached(const BrickTask& t) const
    {
        return m_cache.find(t.level, t.id, std::size_t(t.dataCount[0] * t.dataCount[1] * t.dataCount[2])) != nullptr;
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
    std::function<void(const BrickTask&)> m_beforeLoad;
};

inline hd::BrickView brickView(const BrickTask& t, const BrickSlot& s)
{
    return {s.base, int(t.dataCount[0]), int(t.dataCount[1]), int(t.dataCount[2]), s.strideY, s.strideZ,
            {float(t.dataLo[0]), float(t.dataLo[1]), float(t.dataLo[2])}};
}

} // namespace vx::stages
