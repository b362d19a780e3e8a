/// @file stages/cpu/ray_table.hpp
/// @brief The CPU backend's per-frame ray table (the CUDA backend makes its own on the device,
///        gpu/cuda/caster.cu makeRays). Host compilers only.
#pragma once

#include "gpu/hd/raycast.hpp"

namespace vx::stages {

/// gen.ray and hd::setupRay for the pixels [x0, x1) of row y, into rays[x0, x1): eight at a
/// time with AVX2 where the build has it, the same float operations in the same order, so the
/// same bits as the scalar pair. A ray that misses the volume gets length 0 (its other fields
/// are unspecified, as setupRay leaves them).
void setupRayRow(const hd::RayGen<float>& gen, const hd::VolumeFrame<float>& vf, int y, int x0, int x1, hd::RaySetup<float>* rays);

} // namespace vx::stages
