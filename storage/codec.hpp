/// @file storage/codec.hpp
/// @brief Chunk codecs: the HDF5 filters the fast read path decodes itself (zstd 32015,
///        deflate 1, shuffle 2, fletcher32 3) and the encoders `voxstream brick` writes with. Thread-safe,
///        no HDF5 calls (they run in parallel tasks outside the storage mutex). Host only.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

namespace vx::storage {

/// HDF5 filter ids (the registered ones).
inline constexpr unsigned kFilterDeflate = 1;
inline constexpr unsigned kFilterShuffle = 2;
inline constexpr unsigned kFilterFletcher32 = 3;
inline constexpr unsigned kFilterZstd = 32015;

/// One filter of a dataset's pipeline, in the order HDF5 applies it when writing.
struct FilterStep {
    unsigned id = 0;
    std::vector<unsigned> params; ///< cd_values
};

/// HDF5's Fletcher-32 (H5_checksum_fletcher32): 16-bit big-endian words, an odd last byte
/// as the high half of one. The fletcher32 filter stores it after the chunk, little-endian.
std::uint32_t fletcher32(std::span<const std::byte> data) noexcept;

/// True when decodeChunk handles every filter in the pipeline (else: HDF5 hyperslab reads).
bool canDecode(std::span<const FilterStep> pipeline) noexcept;

/// Undoes the pipeline on one raw chunk as H5Dread_chunk returns it; a fletcher32 step checks
/// the chunk's checksum (unless masked off) and drops it. filterMask is the
/// chunk's mask (bit i set: filter i was skipped for this chunk). elementSize is the dtype
/// size (shuffle's unit; a shuffle step with cd_values[0], which HDF5 stores, uses that
/// instead, as HDF5 does). The result must be exactly expectedBytes, out.size(). raw must
/// not overlap out. Uses per-thread zstd/zlib contexts and scratch buffers: call from any
/// thread.
/// @throw vx::InputError "corrupt chunk: ..." for bytes that do not decode to that size.
/// @throw vx::Error when zstd/zlib cannot get memory; VX_CHECK when !canDecode(pipeline).
void decodeChunk(std::span<const std::byte> raw, std::span<const FilterStep> pipeline, std::uint32_t filterMask,
                 std::size_t elementSize, std::size_t expectedBytes, std::span<std::byte> out);
/// The same into a vector, resized to expectedBytes.
void decodeChunk(std::span<const std::byte> raw, std::span<const FilterStep> pipeline, std::uint32_t filterMask,
                 std::size_t elementSize, std::size_t expectedBytes, std::vector<std::byte>& out);

/// Byte shuffle (HDF5 filter 2 layout): all first bytes of the elements, then all second
/// bytes, ...; a tail shorter than one element is copied as is. Element sizes 0 and 1 copy.
/// in and out have the same size and do not overlap (VX_CHECK).
void shuffleBytes(std::span<const std::byte> in, std::size_t elementSize, std::span<std::byte> out);
void unshuffleBytes(std::span<const std::byte> in, std::size_t elementSize, std::span<std::byte> out);

/// zstd frame of `in` at `level` (1..22); appended to out after clearing it. The frame
/// records its content size and carries no checksum (as the plugin and h5py write).
/// @throw vx::InputError for a level out of range.
void zstdCompress(std::span<const std::byte> in, int level, std::vector<std::byte>& out);

} // namespace vx::storage
