/// @file storage/dtype.hpp
/// @brief Voxel value conversion between stored dtypes and float32, checked size arithmetic,
///        and the "X,Y,Z" text the CLI takes. Host compilers only.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>

#include "storage/volume.hpp"

namespace vx::storage {

/// Converts values stored as t (little-endian, which is the host order) to float32:
/// dst.size() values from src.size() == dst.size() * dtypeSize(t) bytes. Thread-safe.
void convertToFloat(DType t, std::span<const std::byte> src, std::span<float> dst);

/// Converts float32 to t: integers are rounded to nearest (halves away from zero) and
/// saturated to the type's range, NaN becomes 0; f64 widens, f32 copies. Thread-safe.
void convertFromFloat(DType t, std::span<const float> src, std::span<std::byte> dst);

/// The value convertFromFloat stores for v, as a double (monotone in v, so the min/max of
/// the stored values are the quantized min/max of the inputs).
double quantize(DType t, double v) noexcept;

/// The largest value of an integer dtype ("full range" scaling in `voxstream make`); 1 for floats.
double dtypeMax(DType t) noexcept;

/// dims[0] * dims[1] * dims[2] after checking each is >= 1 and that the byte count
/// (times dtypeSize(t)) fits in int64. @throw vx::InputError "<what>: ..." otherwise.
std::int64_t checkedVoxelCount(const Index3& dims, DType t, std::string_view what);

/// "100x37x25".
std::string dimsText(const Index3& dims);

/// Parses "X,Y,Z" (also "XxYxZ") into three integers >= 1 and <= 2^31.
/// @throw vx::InputError naming what (e.g. "--dims") and the text.
Index3 parseIndex3(std::string_view text, std::string_view what);

/// Parses "X,Y,Z" into three finite doubles; positive requires each > 0.
/// @throw vx::InputError naming what and the text.
Vec3d parseVec3(std::string_view text, std::string_view what, bool positive);

} // namespace vx::storage
