/// @file stages/macrocells.hpp
/// @brief Empty-space skipping inside a brick: which macrocells the transfer function leaves
///        transparent, their reach (the CPU's 16-lane loop) and the part of a brick that holds
///        opacity (the brick cut). Host compilers only.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "gpu/hd/raycast.hpp"
#include "stages/brick_ranges.hpp"
#include "stages/frame_context.hpp"
#include "stages/frame_plan.hpp"

namespace vx::stages {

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

} // namespace vx::stages
