#include "storage/dtype.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>

#include "pipeline/error.hpp"

namespace vx::storage {

// Raw files and the conversions below are little-endian; every target of this project is.
static_assert(std::endian::native == std::endian::little, "storage/ assumes a little-endian host");

std::string_view dtypeName(DType t) noexcept
{
    switch (t) {
    case DType::U8:
        return "u8";
    case DType::I8:
        return "i8";
    case DType::U16:
        return "u16";
    case DType::I16:
        return "i16";
    case DType::U32:
        return "u32";
    case DType::I32:
        return "i32";
    case DType::F32:
        return "f32";
    case DType::F64:
        return "f64";
    }
    return "?";
}

std::size_t dtypeSize(DType t) noexcept
{
    switch (t) {
    case DType::U8:
    case DType::I8:
        return 1;
    case DType::U16:
    case DType::I16:
        return 2;
    case DType::U32:
    case DType::I32:
    case DType::F32:
        return 4;
    case DType::F64:
        return 8;
    }
    return 0;
}

DType parseDType(std::string_view text)
{
    struct Name {
        std::string_view ours;
        std::string_view numpy;
        DType type;
    };
    static constexpr Name kNames[] = {
        {"u8", "uint8", DType::U8},     {"i8", "int8", DType::I8},      {"u16", "uint16", DType::U16},
        {"i16", "int16", DType::I16},   {"u32", "uint32", DType::U32},  {"i32", "int32", DType::I32},
        {"f32", "float32", DType::F32}, {"f64", "float64", DType::F64},
    };
    for (const Name& n : kNames) {
        if (text == n.ours || text == n.numpy) {
            return n.type;
        }
    }
    throw InputError("unknown dtype '" + printableText(text) + "' (use u8, i8, u16, i16, u32, i32, f32 or f64)");
}

namespace {

template <class T> void toFloat(const std::byte* src, float* dst, std::size_t n)
{
    if constexpr (std::is_same_v<T, float>) {
        std::memcpy(dst, src, n * sizeof(float));
    } else if constexpr (std::is_same_v<T, double>) {
        // Beyond float32's range a value becomes +-inf, as IEEE rounding of the conversion has it
        // (a plain cast would be undefined behaviour): every reader converts here, so info,
        // render and brick see the same voxels.
        constexpr double kMax = double(std::numeric_limits<float>::max());
        constexpr float kInf = std::numeric_limits<float>::infinity();
        for (std::size_t i = 0; i < n; ++i) {
            double v;
            std::memcpy(&v, src + i * sizeof(double), sizeof(double));
            dst[i] = v > kMax ? kInf : v < -kMax ? -kInf : static_cast<float>(v);
        }
    } else {
        for (std::size_t i = 0; i < n; ++i) {
            T v;
            std::memcpy(&v, src + i * sizeof(T), sizeof(T)); // src may be unaligned
            dst[i] = static_cast<float>(v);
        }
    }
}

template <class T> T saturate(double v) noexcept
{
    if constexpr (std::is_floating_point_v<T>) {
        return static_cast<T>(v);
    } else {
        if (std::isnan(v)) {
            return T(0);
        }
        constexpr double lo = static_cast<double>(std::numeric_limits<T>::lowest());
        constexpr double hi = static_cast<double>(std::numeric_limits<T>::max());
        const double r = std::round(v);
        if (r <= lo) {
            return std::numeric_limits<T>::lowest();
        }
        if (r >= hi) {
            return std::numeric_limits<T>::max();
        }
        return static_cast<T>(r);
    }
}

template <class T> void fromFloat(const float* src, std::byte* dst, std::size_t n)
{
    if constexpr (std::is_same_v<T, float>) {
        std::memcpy(dst, src, n * sizeof(float));
    } else {
        for (std::size_t i = 0; i < n; ++i) {
            const T v = saturate<T>(static_cast<double>(src[i]));
            std::memcpy(dst + i * sizeof(T), &v, sizeof(T));
        }
    }
}

template <class F> decltype(auto) dispatch(DType t, F&& f)
{
    switch (t) {
    case DType::U8:
        return f(std::uint8_t{});
    case DType::I8:
        return f(std::int8_t{});
    case DType::U16:
        return f(std::uint16_t{});
    case DType::I16:
        return f(std::int16_t{});
    case DType::U32:
        return f(std::uint32_t{});
    case DType::I32:
        return f(std::int32_t{});
    case DType::F32:
        return f(float{});
    case DType::F64:
        return f(double{});
    }
    return f(float{});
}

} // namespace

void convertToFloat(DType t, std::span<const std::byte> src, std::span<float> dst)
{
    VX_CHECK(src.size() == dst.size() * dtypeSize(t));
    dispatch(t, [&](auto tag) { toFloat<decltype(tag)>(src.data(), dst.data(), dst.size()); });
}

void convertFromFloat(DType t, std::span<const float> src, std::span<std::byte> dst)
{
    VX_CHECK(dst.size() == src.size() * dtypeSize(t));
    dispatch(t, [&](auto tag) { fromFloat<decltype(tag)>(src.data(), dst.data(), src.size()); });
}

double quantize(DType t, double v) noexcept
{
    return dispatch(t, [&](auto tag) {
        using T = decltype(tag);
        if constexpr (std::is_same_v<T, float>) {
            return static_cast<double>(static_cast<float>(v));
        } else {
            return static_cast<double>(saturate<T>(v));
        }
    });
}

double dtypeMax(DType t) noexcept
{
    return dispatch(t, [](auto tag) {
        using T = decltype(tag);
        if constexpr (std::is_floating_point_v<T>) {
            return 1.0;
        } else {
            return static_cast<double>(std::numeric_limits<T>::max());
        }
    });
}

std::int64_t checkedVoxelCount(const Index3& dims, DType t, std::string_view what)
{
    for (std::int64_t d : dims) {
        if (d < 1) {
            throw InputError(std::string(what) + ": dims " + dimsText(dims) + " must each be >= 1");
        }
    }
    for (std::int64_t d : dims) {
        if (d > kMaxVolumeAxis) {
            throw InputError(std::string(what) + ": dims " + dimsText(dims) + " are too large (at most 2^31 per axis)");
        }
    }
    std::int64_t count = 0;
    std::int64_t bytes = 0;
    if (__builtin_mul_overflow(dims[0], dims[1], &count) || __builtin_mul_overflow(count, dims[2], &count) ||
        __builtin_mul_overflow(count, static_cast<std::int64_t>(dtypeSize(t)), &bytes)) {
        throw InputError(std::string(what) + ": dims " + dimsText(dims) + " " + std::string(dtypeName(t)) +
                         " are too large (byte count overflows 64 bits)");
    }
    if (count > kMaxVolumeVoxels) {
        throw InputError(std::string(what) + ": dims " + dimsText(dims) + " are too large (" + std::to_string(count) +
                         " voxels, at most 2^42)");
    }
    return count;
}

std::string dimsText(const Index3& dims)
{
    return std::to_string(dims[0]) + "x" + std::to_string(dims[1]) + "x" + std::to_string(dims[2]);
}

std::string sizeText(std::uint64_t bytes)
{
    char buf[32];
    const double b = static_cast<double>(bytes);
    if (bytes < 1024) {
        std::snprintf(buf, sizeof buf, "%llu bytes", static_cast<unsigned long long>(bytes));
    } else if (bytes < (1u << 20)) {
        std::snprintf(buf, sizeof buf, "%.1f KiB", b / 1024);
    } else if (bytes < (1ull << 30)) {
        std::snprintf(buf, sizeof buf, "%.1f MiB", b / (1 << 20));
    } else {
        std::snprintf(buf, sizeof buf, "%.1f GiB", b / (1 << 30));
    }
    return buf;
}

} // namespace vx::storage
