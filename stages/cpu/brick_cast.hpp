/// @file stages/cpu/brick_cast.hpp
/// @brief What every CPU mapper does with a loaded brick before casting its rays. Host
///        compilers only.
#pragma once

#include <atomic>

#include "gpu/hd/raycast.hpp"
#include "stages/brick_source.hpp"
#include "stages/frame_context.hpp"
#include "stages/macrocells.hpp"
#include "stages/technique.hpp"

namespace vx::stages {

/// Counts the brick as cast or empty, works out its macrocells (for techniques whose
/// transparent samples add nothing) and calls cast(area, sampler, cells): level 0 with the
/// brick's own view, cut to its occupied macrocells; a coarser level through hd::ScaledView.
/// reach: the cells' reach too (the 16-lane loop takes it). Nothing is called for an occluded
/// brick, one that shows nothing, or a cut that leaves no pixel.
template <class Tech, class Cast>
void castBrick(const Tech& tech, const FrameContext& ctx, MapperCounters& counters, const BrickTask& t, const BrickSlot& slot, bool reach,
               Cast&& cast)
{
    if (slot.occluded) return;
    if (castsNothing(tech, ctx, slot.anyFinite, slot.lo, slot.hi)) {
        counters.bricksEmpty.fetch_add(1, std::memory_order_relaxed);
        return;
    }
    counters.bricksCast.fetch_add(1, std::memory_order_relaxed);
    const hd::BrickView view = brickView(t, slot);
    BrickRange& range = *slot.range;
    bool cellSkip = false;
    if constexpr (Tech::kOpacitySkips) {
        // The transfer function decides which macrocells are empty, once a brick (they are kept
        // with its ranges across frames). Pre-integrated segments read values up to half a step
        // outside their macrocell: no macrocell skipping then (hd::marchDvrPreintegrated);
        // whole bricks still are.
        if (ctx.skipEmpty && ctx.preint.rgba == nullptr) {
            knowCells(ctx, range, reach);
            cellSkip = range.emptyCellCount > 0;
        }
    }
    hd::MacroCells cells{cellSkip ? range.emptyCells.data() : nullptr, range.mx, range.my, range.mz, kMacroCell, view.lo};
    if (cellSkip && reach) cells.reach = range.cellReach.data();
    if (t.level == 0) {
        BrickArea area = BrickArea::of(t);
        if (cellSkip && !cutToOccupied(ctx, range, view.lo, area)) return;
        cast(area, view, cells);
        return;
    }
    hd::ScaledView scaled{view, {}, {}, {}};
    levelTransform(t.level, scaled.scale, scaled.offset);
    scaled.extent = {float(t.levelDims[0] - 1), float(t.levelDims[1] - 1), float(t.levelDims[2] - 1)};
    cells.scale = scaled.scale;
    cells.offset = scaled.offset;
    cast(BrickArea::of(t), scaled, cells);
}

} // namespace vx::stages
