/// @file storage/chunk_index.hpp
/// @brief A chunked dataset's chunk index read from the file itself (HDF5 File Format
///        Specification v3: object header v2, Data Layout message v4, Fixed Array or Single
///        Chunk index), so chunk reads become plain preads with no HDF5 call and no lock.
///        Host compilers only; include only from storage/ and its tests (pulls in hdf5.h).
///
/// Why: HDF5 1.10 finds a chunk only under its one process-wide lock (H5Dread_chunk), and has
/// no O(1) public call for a chunk's address (H5Dget_chunk_info* walk the whole index). The
/// Fixed Array index that 1.10-format files give fixed-size datasets is a flat array on disk:
/// read once at open, it answers every later lookup.
///
/// Error tier: readChunkTable never throws for what it finds in the file: anything it does not
/// fully understand or that fails a check (another index type, a bad signature or checksum, an
/// address past the end of the file) is nullopt with the reason, and the caller keeps the
/// H5Dread_chunk path, which is always correct. Thread-safety: readChunkTable takes the
/// storage mutex for its HDF5 calls; lookup3 and the table it returns are plain data.
#pragma once

#include <hdf5.h>

#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace vx::storage::h5 {

/// Bob Jenkins' lookup3 hashlittle(), byte by byte: HDF5's metadata checksum
/// (H5_checksum_lookup3, called with initval 0 by H5_checksum_metadata).
std::uint32_t lookup3(const void* data, std::size_t n, std::uint32_t initval = 0) noexcept;

/// One chunk's place in the file.
struct ChunkLocation {
    std::uint64_t address = 0;    ///< absolute file offset: HDF5's address plus the userblock
    std::uint32_t size = 0;       ///< stored bytes; 0: never written (reads as the fill value)
    std::uint32_t filterMask = 0; ///< bit i set: filter i of the pipeline was not applied
};
static_assert(sizeof(ChunkLocation) == 16);

/// What the caller already knows of the dataset; the file's index must agree with all of it.
struct ChunkIndexExpect {
    std::vector<hsize_t> dims;          ///< dataset extent, HDF5 order (slowest first)
    std::vector<hsize_t> chunk;         ///< chunk shape, HDF5 order
    std::size_t elementSize = 0;        ///< bytes a value
    bool filtered = false;              ///< the dataset has a filter pipeline
    std::uint64_t maxStoredBytes = 0;   ///< more stored bytes than this for one chunk: do not trust the index
};

struct ChunkTable {
    /// Indexed by the chunk's linear index: row-major over the chunk grid in HDF5's dimension
    /// order (z slowest), as HDF5's own index numbers them.
    std::vector<ChunkLocation> chunks;
    const char* indexType = "";   ///< "fixed array" or "single chunk"
    unsigned pageBits = 0;        ///< fixed array: log2 of the entries a data block page holds
    std::size_t pages = 0;        ///< fixed array data block pages (0: not paged)
    std::uint64_t dataBlockAddress = 0; ///< absolute; 0 when none (every chunk unwritten)
};

/// Largest table built (16 bytes a chunk: 64 MiB); a dataset of more chunks keeps H5Dread_chunk.
inline constexpr std::size_t kMaxTableChunks = std::size_t(1) << 22;

/// Reads dset's chunk index through fd (a descriptor of the same file, opened by the caller)
/// and returns every chunk's address, stored size and filter mask; nullopt (with the reason
/// in *whyNot when given) where the index is not one this reads, or anything does not check.
/// Costs one pass over the index: call once per dataset, at open.
std::optional<ChunkTable> readChunkTable(hid_t dset, int fd, const ChunkIndexExpect& expect,
                                         std::string* whyNot = nullptr);

} // namespace vx::storage::h5
