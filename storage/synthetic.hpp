/// @file storage/synthetic.hpp
/// @brief Deterministic synthetic volumes for `voxstream make`, tests and benchmarks.
///        Host compilers only.
#pragma once

#include <cstdint>
#include <memory>
#include <span>
#include <string_view>

#include "storage/volume.hpp"

namespace vx::storage {

enum class SyntheticKind { MarschnerLobb, Sphere, Box, Shells, Supernova, Plume };

/// "marschner-lobb", "sphere", "box", "shells", "supernova", "plume".
/// @throw vx::InputError for other names.
SyntheticKind parseSyntheticKind(std::string_view name);
std::string_view syntheticKindName(SyntheticKind kind) noexcept;

/// Fills z-slices [z0, z0 + nz) of a dims-sized volume (x fastest), values in [0, 1].
/// Voxel (i, j, k) maps to [-1, 1]^3 by p = 2 * i / (n - 1) - 1 per axis (0 for n == 1).
/// Parallel (oneTBB); the result depends only on (kind, dims, seed), not on slab boundaries.
void generateSlab(SyntheticKind kind, const Index3& dims, std::uint64_t seed, std::int64_t z0,
                  std::int64_t nz, std::span<float> out);

/// Fills the box [lo, lo + count) (x fastest); the same values generateSlab gives there.
void generateBox(SyntheticKind kind, const Index3& dims, std::uint64_t seed, const Index3& lo, const Index3& count,
                 std::span<float> out);

/// A volume that computes its voxels when read (never stored whole): lets `voxstream make`
/// write a brick store of any size straight away. Integer dtypes hold round(v * max) as the
/// stored file would. Thread-safe.
std::unique_ptr<VolumeSource> syntheticVolume(SyntheticKind kind, const Index3& dims, std::uint64_t seed, DType dtype,
                                              const Vec3d& spacing, const Vec3d& origin);

} // namespace vx::storage
