/// @file stages/cpu/dvr_mapper.hpp
/// @brief The CPU backend's DVR mapper: hd::Dvr's cast, with rays set up and marched eight or
///        sixteen at a time (stages/cpu/dvr_packet.hpp) and early termination across bricks.
///        Host compilers only.
#pragma once

#include <algorithm>
#include <array>
#include <atomic>
#include <bit>
#include <cmath>
#include <cstdint>
#include <span>
#include <type_traits>

#include <tbb/blocked_range2d.h>
#include <tbb/parallel_for.h>

#include "gpu/hd/dvr.hpp"
#include "pipeline/mapreduce.hpp"
#include "stages/brick_source.hpp"
#include "stages/cpu/brick_cast.hpp"
#include "stages/cpu/dvr_packet.hpp"
#include "stages/frame_context.hpp"
#include "stages/macrocells.hpp"
#include "stages/technique.hpp"

namespace vx::stages {

/// FrameContext::frontT entries: the first segment after every fragment in the product (high
/// half) and the product's bits (low half).
inline constexpr std::uint64_t packFront(std::uint32_t end, float t) noexcept
{
    return (std::uint64_t(end) << 32) | std::bit_cast<std::uint32_t>(t);
}
inline constexpr std::uint64_t kFrontNone = packFront(0, 1.0f);

/// Emission-absorption ray casting of one brick into one fragment per covered pixel: hd::Dvr's
/// cast (brickSpan, marchDvr, the fragment), with the interior segments of a tile's rays
/// marched in packets. Early termination as gpu/hd/dvr.hpp says: the fragment is flagged
/// (hd::kTerminated) and the pixel remembers where, so that bricks behind it skip the pixel.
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
    static constexpr bool kRayScopeErt = true; ///< ctx.frontT (--ert-scope ray) is honoured

    /// ctx.opaqueU must hold width * height entries, all +inf at the start of the frame.
    DvrMapper(const hd::Dvr&, const FrameContext& ctx, MapperCounters& counters)
        : m_ctx(ctx), m_counters(counters), m_opaqueU(ctx.opaqueU), m_frontT(ctx.frontT), m_packetTable(ctx.tf)
    {
        VX_CHECK(m_opaqueU != nullptr);
    }

    std::size_t maxValues(const BrickTask& t) const { return std::size_t(t.footprintPixels()); }

    void map(const BrickTask& t, const BrickSlot& slot, pipeline::Emitter<Value>& out)
    {
        castBrick(hd::Dvr{}, m_ctx, m_counters, t, slot, true, [&](const BrickArea& area, const auto& sampler, const hd::MacroCells& cells) {
            cast(t, area, sampler, cells, out);
        });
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
        [[maybe_unused]] const int lanesWide = packets ? c.packetLanes : 0; // 16: marchJobs16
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
                    const std::uint32_t seq = std::uint32_t(px.a) | (lane.stopped >= 0 ? hd::kTerminated : 0u);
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
                hd::RaySpan<float> s;
                if (!hd::brickSpan<hd::Dvr>(c, ray, x, y, box, nearT, m_opaqueU[key].load(std::memory_order_relaxed), s)) return;
                addPixel(key, ray, s.grid, s.n, s.a, s.b);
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

} // namespace vx::stages
