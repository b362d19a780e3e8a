/// @file storage/dense_box.hpp
/// @brief The one reader of boxes out of a dense array (x fastest, then y, then z) of stored
///        values, converted to float32 and byte-swapped where the file's byte order is not the
///        host's: behind the raw, NRRD (raw and gzip) and .npy sources. Internal to storage/.
///        Host compilers only.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "storage/dtype.hpp"
#include "storage/volume.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::detail {

/// Largest single fetch into a staging buffer (or straight into dst).
inline constexpr std::size_t kDenseFetchBytes = 8u << 20;

/// Reads box [lo, lo + count) of a dense array of `dtype` and extent dims (byte-swapped when
/// swap) into dst, x fastest. fetch(byteOffset, span) fills the span with the stored bytes at
/// byteOffset from the array's first byte; it is called with strictly increasing,
/// non-overlapping offsets, so a sequential decoder (gzip) can serve it as well as pread.
///  - Whole rows: contiguous runs (all of the box when it holds whole slices, else each
///    slice's rows), fetched kDenseFetchBytes at a time; f32 in host order straight into dst.
///  - Part rows (a brick): one fetch per z-slice spanning all its rows when that reads at most
///    8x the bytes needed (a call per short row costs more than the extra copy), else per row.
/// Thread-safe when fetch is (each call has its own staging buffer).
template <class Fetch>
void readDenseBox(const Index3& dims, DType dtype, bool swap, const Index3& lo, const Index3& count, std::span<float> dst,
                  Fetch&& fetch)
{
    const Index3& d = dims;
    const std::size_t esize = dtypeSize(dtype);
    const bool direct = dtype == DType::F32 && !swap;
    std::vector<std::byte> staging;
    const auto toFloat = [&](std::span<std::byte> bytes, float* out) {
        if (swap) {
            byteSwapInPlace(bytes, esize);
        }
        convertToFloat(dtype, bytes, std::span<float>(out, bytes.size() / esize));
    };
    // n contiguous stored values starting at element index first -> out.
    const auto run = [&](std::int64_t first, std::size_t n, float* out) {
        const std::int64_t offset = first * static_cast<std::int64_t>(esize);
        if (direct) {
            fetch(offset, std::span<std::byte>(reinterpret_cast<std::byte*>(out), n * esize));
            return;
        }
        staging.resize(n * esize);
        fetch(offset, std::span<std::byte>(staging));
        toFloat(staging, out);
    };
    // A contiguous range of `total` values from element `first`, in blocks.
    const std::int64_t blockElems = std::max<std::int64_t>(1, static_cast<std::int64_t>(kDenseFetchBytes / esize));
    const auto range = [&](std::int64_t first, std::int64_t total, float* out) {
        for (std::int64_t i = 0; i < total; i += blockElems) {
            const std::size_t n = static_cast<std::size_t>(std::min(blockElems, total - i));
            run(first + i, n, out);
            out += n;
        }
    };
    const auto index = [&](std::int64_t x, std::int64_t y, std::int64_t z) { return (z * d[1] + y) * d[0] + x; };
    float* out = dst.data();

    if (lo[0] == 0 && count[0] == d[0]) {
        const std::int64_t rows = count[0] * count[1];
        if (count[2] == 1 || (lo[1] == 0 && count[1] == d[1])) {
            range(index(0, lo[1], lo[2]), rows * count[2], out);
            return;
        }
        for (std::int64_t z = lo[2]; z < lo[2] + count[2]; ++z, out += rows) {
            range(index(0, lo[1], z), rows, out);
        }
        return;
    }
    const std::int64_t spanElems = (count[1] - 1) * d[0] + count[0];
    const bool spanRead = spanElems <= 8 * count[0] * count[1] && spanElems <= blockElems;
    for (std::int64_t z = lo[2]; z < lo[2] + count[2]; ++z) {
        if (spanRead) {
            staging.resize(static_cast<std::size_t>(spanElems) * esize);
            fetch(index(lo[0], lo[1], z) * static_cast<std::int64_t>(esize), std::span<std::byte>(staging));
            for (std::int64_t j = 0; j < count[1]; ++j) {
                toFloat(std::span<std::byte>(staging).subspan(static_cast<std::size_t>(j * d[0]) * esize,
                                                              static_cast<std::size_t>(count[0]) * esize),
                        out);
                out += count[0];
            }
            continue;
        }
        for (std::int64_t y = lo[1]; y < lo[1] + count[1]; ++y) {
            run(index(lo[0], y, z), static_cast<std::size_t>(count[0]), out);
            out += count[0];
        }
    }
}

} // namespace vx::storage::detail
