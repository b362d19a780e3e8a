/// @file storage/dtype.hpp
/// @brief Voxel value conversion between stored dtypes and float32 and checked size
///        arithmetic. Host compilers only.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>

#include "storage/volume.hpp"

namespace vx::storage {

/// Converts values stored as t (little-endian, which is the host order) to float32:
/// dst.size() values from src.size() == dst.size() * dtypeSize(t) bytes. f64 values beyond
/// float32's range (|v| > 3.4028235e38) become +-inf, rounded as IEEE rounds them; NaN stays
/// NaN. Every reader converts here. Thread-safe.
void convertToFloat(DType t, std::span<const std::byte> src, std::span<float> dst);

/// Converts float32 to t: integers are rounded to nearest (halves away from zero) and
/// saturated to the type's range, NaN becomes 0; f64 widens, f32 copies. Thread-safe.
void convertFromFloat(DType t, std::span<const float> src, std::span<std::byte> dst);

/// The value convertFromFloat stores for v, as a double (monotone in v, so the min/max of
/// the stored values are the quantized min/max of the inputs).
double quantize(DType t, double v) noexcept;

/// The largest value of an integer dtype ("full range" scaling in `voxstream make`); 1 for floats.
double dtypeMax(DType t) noexcept;

/// Largest volume any reader, writer or option accepts: 2^31 voxels per axis (index
/// arithmetic in 64 bits never overflows) and 2^42 in all (16384^3; a frame plans one brick
/// task per 64^3 voxels, so a larger volume, which only a hostile header declares, would hang
/// planning or exhaust memory before reading a byte).
inline constexpr std::int64_t kMaxVolumeAxis = std::int64_t(1) << 31;
inline constexpr std::int64_t kMaxVolumeVoxels = std::int64_t(1) << 42;

/// dims[0] * dims[1] * dims[2] after checking each is in [1, kMaxVolumeAxis], the product is
/// at most kMaxVolumeVoxels and the byte count (times dtypeSize(t)) fits in int64.
/// @throw vx::InputError "<what>: ..." otherwise.
std::int64_t checkedVoxelCount(const Index3& dims, DType t, std::string_view what);

/// "100x37x25".
std::string dimsText(const Index3& dims);

/// "512 bytes", "1.5 KiB", "32.0 MiB", "2.0 GiB".
std::string sizeText(std::uint64_t bytes);

} // namespace vx::storage
