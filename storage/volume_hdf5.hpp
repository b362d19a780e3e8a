/// @file storage/volume_hdf5.hpp
/// @brief Internal to storage/: the HDF5 back-end's source type, shared by volume_hdf5.cpp (opening,
///        metadata, hyperslab reads) and hdf5_chunk_reads.cpp (the chunk fast path), and what its
///        writer (hdf5_writer.cpp) shares with them. Host compilers only (pulls in hdf5.h).
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "storage/chunk_cache.hpp"
#include "storage/chunk_index.hpp"
#include "storage/codec.hpp"
#include "storage/hdf5_util.hpp"
#include "storage/posix_file.hpp"
#include "storage/volume.hpp"

namespace vx::storage::detail {

/// Stored bytes beyond what a chunk decodes to, plus compressors' worst-case growth (zstd and
/// deflate add well under 1%, and HDF5 stores a chunk its filters expanded unfiltered), mean
/// a corrupt chunk index.
inline std::size_t maxStoredBytes(std::size_t chunkBytes) { return chunkBytes + chunkBytes / 8 + (64u << 10); }

/// HDF5's advice for a chunk cache's hash table: a prime about 100 times the number of chunks
/// the cache holds. Never below 12421, so small chunks in a 64 MiB cache still hash well;
/// capped to keep the table small.
std::size_t chunkCacheSlots(std::size_t cacheBytes, std::size_t chunkBytes);

/// The native HDF5 memory type of dt (H5T_NATIVE_UINT8, ..., H5T_NATIVE_DOUBLE).
hid_t memoryType(DType t);

class Hdf5VolumeSource final : public VolumeSource {
public:
    Hdf5VolumeSource(const std::string& file, const std::string& dataset, const std::string& name,
                     const OpenOptions& options);

    const VolumeInfo& info() const noexcept override { return m_info; }
    void read(const Index3& lo, const Index3& count, std::span<float> dst) const override;
    void readStrided(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                     BlockSink* sink) const override;
    IoCounters ioCounters() const override;
    void setCacheCapacity(std::size_t bytes) override { m_cacheBytes = bytes; }
    std::size_t cacheCapacity() const noexcept override { return m_fastPath ? m_cacheBytes : 0; }
    bool setChunkCheck(ChunkCheck check) override
    {
        if (!m_fastPath) return false;
        m_chunkCheck = std::move(check);
        return true;
    }
    void prefetch(const Index3& lo, const Index3& count) const override;
    const UnwrittenChunks* unwrittenChunks() const noexcept override { return m_unwritten ? &*m_unwritten : nullptr; }

private:
    /// The chunks a read of the box touches, z slowest; whole: the box is exactly one chunk
    /// (read without the cache).
    std::vector<Index3> chunksOf(const Index3& lo, const Index3& count, bool& whole) const;
    /// The fast path: raw chunks under the storage mutex, decoded in parallel outside it,
    /// through the chunk cache.
    void readChunked(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                     BlockSink* sink) const;
    /// wait = false: nullptr when another reader is decoding the chunk right now.
    ChunkCache::Ptr decodedChunk(const Index3& chunkIndex, bool wait = true) const;
    /// Reads chunk ci's stored bytes and decodes them into `decoded` (resized to a chunk).
    void loadChunk(const Index3& ci, std::uint64_t key, ChunkCache::Bytes& decoded) const;
    std::uint64_t chunkKey(const Index3& ci) const noexcept;

    /// The constructor's work; HDF5 failures become InputErrors in the constructor.
    void open(const std::string& file, const std::string& dataset);
    void openFile(const std::string& file);
    /// Opens the object at path, whose link exists. @throw vx::InputError when it leads nowhere.
    h5::Id openLinked(const std::string& path);
    void checkPath(const std::string& dataset);
    void readShapeAndType();
    void readLayout();
    void readAttributes();
    /// Files the dataset's storage lies in besides this one (external storage, a virtual
    /// dataset's sources): checked before HDF5 opens any (OpenOptions::allowExternalFiles).
    void checkOtherFiles(const std::string& file);
    /// Builds m_chunkTable from the file's own chunk index when it is one voxstream reads
    /// (h5::readChunkTable); otherwise leaves it empty: chunks then go through H5Dread_chunk.
    void readChunkIndex();
    /// The fill value (m_fill) and, from the chunk index, which chunks were written (m_unwritten).
    void readFillAndPresence();

    VolumeInfo m_info;
    OpenOptions m_options;
    std::string m_dataset;
    std::string m_fileName; ///< the file as named
    std::string m_missingFilter; ///< a filter HDF5 cannot apply here; reads will fail
    h5::Id m_file;
    h5::Id m_dset;
    std::vector<FilterStep> m_pipeline;
    h5::Id m_memType;                ///< set: hyperslabs read in this type (h5py bool), else memoryType(dtype)
    std::size_t m_chunkSteps = 1;    ///< time steps one chunk of a 4-D dataset holds
    std::int64_t m_time = -1;        ///< the time step of a 4-D dataset (t, z, y, x); -1: 3-D
    std::vector<std::byte> m_fill; ///< one value of the dtype: what unwritten chunks hold
    std::optional<UnwrittenChunks> m_unwritten;
    bool m_fastPath = false;
    /// Set: chunk linear index -> place in the file, read from m_map (else with pread on m_fd), no HDF5 call.
    std::vector<h5::ChunkLocation> m_chunkTable;
    posix::Fd m_fd; ///< from openFile; kept when the chunk table reads through it
    bool m_keepFd = false;
    posix::MappedFile m_map;
    bool m_nativeOrder = true; ///< stored little-endian (or one byte): chunk bytes convert as they are
    std::size_t m_cacheBytes = std::size_t(256) << 20;
    ChunkCheck m_chunkCheck; ///< set before the first read, then only called
    mutable std::once_flag m_cacheOnce;
    mutable std::unique_ptr<ChunkCache> m_cache;
    mutable std::atomic<std::uint64_t> m_bytesRead{0}, m_bytesDecoded{0};
};

} // namespace vx::storage::detail
