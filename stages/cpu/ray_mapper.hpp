/// @file stages/cpu/ray_mapper.hpp
/// @brief The CPU backend's mapper for any technique: each pixel of a brick's footprint runs
///        the technique's hd cast (hd::brickSpan, hd::castSpan) over the assembled brick, one
///        ray at a time. Host compilers only.
#pragma once

#include <array>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <span>

#include <tbb/blocked_range2d.h>
#include <tbb/parallel_for.h>

#include "gpu/hd/technique.hpp"
#include "pipeline/error.hpp"
#include "pipeline/mapreduce.hpp"
#include "stages/brick_source.hpp"
#include "stages/cpu/brick_cast.hpp"
#include "stages/frame_context.hpp"
#include "stages/macrocells.hpp"
#include "stages/technique.hpp"

namespace vx::stages {

template <class Tech>
class RayMapper {
public:
    using Value = typename Tech::Fragment;
    static constexpr bool kRayScopeErt = false; ///< a ray terminates on its fragment's own opacity

    /// Terminating techniques: ctx.opaqueU must hold width * height entries, all +inf at the
    /// start of the frame.
    RayMapper(const Tech& tech, const FrameContext& ctx, MapperCounters& counters) : m_tech(tech), m_ctx(ctx), m_counters(counters)
    {
        if constexpr (Tech::kTerminates) VX_CHECK(ctx.opaqueU != nullptr);
    }

    std::size_t maxValues(const BrickTask& t) const { return std::size_t(t.footprintPixels()) * std::size_t(Tech::kMaxFragments); }

    void map(const BrickTask& t, const BrickSlot& slot, pipeline::Emitter<Value>& out)
    {
        castBrick(m_tech, m_ctx, m_counters, t, slot, false, [&](const BrickArea& area, const auto& sampler, const hd::MacroCells& cells) {
            cast(t, area, sampler, cells, out);
        });
    }

private:
    template <class Sampler>
    void cast(const BrickTask& t, const BrickArea& area, const Sampler& view, const hd::MacroCells& cells, pipeline::Emitter<Value>& out)
    {
        const FrameContext& c = m_ctx;
        // Half a step of margin keeps the cheap depth test conservative under rounding.
        const float nearT = float(t.nearT) - 0.5f * c.grid.dt;
        tbb::parallel_for(tbb::blocked_range2d<int>(area.py0, area.py1, 8, area.px0, area.px1, 32), [&](const tbb::blocked_range2d<int>& r) {
            std::array<Value, 256 + Tech::kMaxFragments> local;
            std::size_t count = 0;
            long samples = 0;
            for (int y = r.rows().begin(); y != r.rows().end(); ++y)
                for (int x = r.cols().begin(); x != r.cols().end(); ++x) {
                    const std::uint32_t key = std::uint32_t(y) * std::uint32_t(c.width) + std::uint32_t(x);
                    const hd::RaySetup<float>& ray = c.rays[key];
                    float opaque = INFINITY;
                    if constexpr (Tech::kTerminates) opaque = c.opaqueU[key].load(std::memory_order_relaxed);
                    hd::RaySpan<float> s;
                    if (!hd::brickSpan<Tech>(c, ray, x, y, area.box, nearT, opaque, s)) continue;
                    float stopU;
                    count += std::size_t(hd::castSpan(m_tech, c, ray, s, key, view, &cells, local.data() + count, stopU, samples));
                    if constexpr (Tech::kTerminates) {
                        // A plain store, as DvrMapper's: a race keeps the larger value, which culls less.
                        if (stopU < opaque) c.opaqueU[key].store(stopU, std::memory_order_relaxed);
                    }
                    if (count + Tech::kMaxFragments > local.size()) {
                        out.emit(std::span<const Value>(local.data(), count));
                        count = 0;
                    }
                }
            out.emit(std::span<const Value>(local.data(), count));
            m_counters.samples.fetch_add(samples, std::memory_order_relaxed);
        });
    }

    Tech m_tech;
    const FrameContext& m_ctx;
    MapperCounters& m_counters;
};

} // namespace vx::stages
