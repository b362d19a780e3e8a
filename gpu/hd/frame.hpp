/// @file gpu/hd/frame.hpp
/// @brief The per-frame constants every cast reads, one flat trivially copyable struct for the
///        CPU mappers, the CUDA kernels (by value, with device pointers) and the reference's
///        marches. g++ and nvcc.
#pragma once

#include <type_traits>

#include "gpu/hd/config.hpp"
#include "gpu/hd/preintegration.hpp"
#include "gpu/hd/raycast.hpp"

namespace vx::hd {

/// What a march needs besides the ray and the brick: how a value becomes color and opacity.
/// The frame's casts take the frame's table (Classifier = TfTable); the reference takes the
/// transfer function evaluated exactly, in double.
template <class T, class Classifier>
struct MarchParams {
    Classifier tf;
    PreintTable preint; ///< rgba == nullptr: the midpoint rule (DVR)
    T invUnit;          ///< 1 / opacity unit (world)
    T stopT;            ///< transmittance at which a ray stops (1 - ert); < 0: never
    Vec3<T> light;      ///< shading: unit direction toward the light (world)
    Vec3<T> invSpacing; ///< world = index / invSpacing per axis (gradients)
};

/// One frame's constants. Pointers are host memory on the CPU and device memory in a kernel's
/// copy (the CUDA caster swaps them in).
struct FrameParams {
    const RaySetup<float>* rays = nullptr; ///< per pixel (y * width + x); length 0: the ray misses
    VolumeFrame<float> volume{};
    SegmentGrid<float> grid{};        ///< without jitter every pixel's grid; with it, grid.dt is the step
    bool jitter = false;              ///< per-pixel grids (gridAt): SegmentGrid::first from the pixel's hash
    TfTable tf{};
    PreintTable preint{nullptr, 0, 0, 0}; ///< DVR interior segments pre-integrated; rgba == nullptr: the midpoint rule
    float invUnit = 1;                ///< 1 / opacity unit (world)
    float stopT = 0;                  ///< transmittance at which a ray stops (1 - ert)
    int width = 0, height = 0;
    int macroCell = 8;                ///< voxel cells per macrocell edge (MacroCells::size)
    Vec3f light{0, 0, 1};             ///< shading: unit direction toward the light (world; the headlight)

    /// The sample grid of pixel (x, y): the same for every brick (hd::jitteredGrid).
    VX_HD_INLINE SegmentGrid<float> gridAt(int x, int y) const { return jitter ? jitteredGrid(grid.dt, x, y) : grid; }
    VX_HD_INLINE MarchParams<float, TfTable> marchParams() const { return {tf, preint, invUnit, stopT, light, volume.invSpacing}; }
};
static_assert(std::is_trivially_copyable_v<FrameParams>);

} // namespace vx::hd
