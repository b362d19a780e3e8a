/// @file stages/frame_plan.hpp
/// @brief Planning one frame: the brick grid, each brick's owned box, apron and screen
///        footprint, culling of bricks outside the view, and a front-to-back order.
///        Host compilers only.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "gpu/hd/raycast.hpp"
#include "stages/camera.hpp"
#include "storage/volume.hpp"

namespace vx::stages {

/// Geometry of the volume as the renderer sees it (after --spacing/--origin overrides).
struct VolumeGeometry {
    storage::Index3 dims;
    storage::Vec3d spacing;
    storage::Vec3d origin;

    Bounds bounds() const;
    hd::VolumeFrame<double> frame() const;
    double minSpacing() const;
    /// ParaView's default ScalarOpacityUnitDistance for this grid: the bounds' diagonal over
    /// the cube root of the number of cells (vtkSMBoundsDomain, "approximate_cell_length"),
    /// cells counted as VTK counts them (an axis of one voxel adds no factor). A single voxel,
    /// with no diagonal: the smallest spacing.
    double defaultOpacityUnit() const;
};

struct BrickTask {
    std::int64_t id = -1;          ///< linear index in the brick grid (x fastest)
    storage::Index3 lo{}, hi{};    ///< owned voxel-index box [lo, hi) (closed on far faces)
    int closedHi = 0;              ///< bit a: hi[a] is the volume's far face
    storage::Index3 dataLo{}, dataCount{}; ///< voxels to load (of `level`): the box plus its apron
    int level = 0;                 ///< level of detail the brick is sampled at (0: full resolution)
    storage::Index3 levelDims{};   ///< dims of that level
    int px0 = 0, py0 = 0, px1 = 0, py1 = 0; ///< screen footprint, half-open pixel rectangle
    double depth = 0;              ///< view depth of the brick center (ties of `visit`)
    std::int64_t visit = 0;        ///< grid planes between the eye and the brick (front-to-back order)
    double nearT = 0;              ///< no ray reaches the brick's box before this distance

    std::int64_t footprintPixels() const { return std::int64_t(px1 - px0) * (py1 - py0); }
    /// Rays through the brick per voxel column of its largest face (footprint pixels over
    /// that face's voxels; the footprint is a bounding rectangle, so an upper estimate).
    double raysPerColumn() const
    {
        const std::int64_t face = std::max({dataCount[0] * dataCount[1], dataCount[1] * dataCount[2], dataCount[0] * dataCount[2],
                                            std::int64_t(1)});
        return double(footprintPixels()) / double(face);
    }
    template <class T>
    hd::BrickBox<T> box() const
    {
        return {{T(lo[0]), T(lo[1]), T(lo[2])}, {T(hi[0]), T(hi[1]), T(hi[2])}, closedHi};
    }
};

struct FramePlan {
    std::vector<BrickTask> bricks; ///< visible bricks in visibility order (no ray meets a brick before one ahead of it)
    std::int64_t bricksTotal = 0;
    std::int64_t bricksOutsideView = 0;
    storage::Index3 grid{};        ///< bricks per axis
};

/// Screen footprint of the world box [lo, hi] as a half-open pixel rectangle [px0, px1) x
/// [py0, py1) holding every pixel whose ray meets the box (empty when it is off screen).
void screenFootprint(const Camera& camera, const hd::Vec3d& lo, const hd::Vec3d& hi, int& px0, int& py0, int& px1, int& py1);

/// Splits the volume into bricks of brickSize voxel cells per edge (the last one per axis
/// smaller), with a one-voxel apron on the high side so that trilinear interpolation of
/// every owned sample reads only the brick's own data.
/// @throw vx::InputError for brickSize < 1.
FramePlan planFrame(const VolumeGeometry& volume, int brickSize, const Camera& camera);

/// Level-0 index -> level-k data space (see hd::ScaledView).
inline void levelTransform(int level, hd::Vec3f& scale, hd::Vec3f& offset)
{
    const float f = std::ldexp(1.0f, -level);
    scale = {f, f, f};
    const float o = -0.5f * (1.0f - f);
    offset = {o, o, o};
}

/// Bricks per axis of brickSize voxel cells (at least one; the last one takes the remainder).
storage::Index3 brickGrid(const VolumeGeometry& volume, int brickSize);

} // namespace vx::stages
