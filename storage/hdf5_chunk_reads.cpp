// HDF5 back-end, the chunk fast path: for filters voxstream decodes itself (zstd, deflate,
// shuffle, none), chunks are found through the file's own chunk index where voxstream reads it
// (storage/chunk_index.hpp; else H5Dread_chunk under the HDF5 lock), read from the mapped file
// or with pread, decoded in parallel outside the lock, checked and kept in the chunk cache.
#include "storage/volume_hdf5.hpp"

#include <algorithm>
#include <cstring>

#include <tbb/parallel_for.h>

#include "pipeline/error.hpp"
#include "pipeline/trace.hpp"
#include "storage/dtype.hpp"

namespace vx::storage::detail {

void Hdf5VolumeSource::readChunkIndex()
{
    // (4-D datasets: their chunks are found by H5Dread_chunk, which takes the time offset)
    if (m_options.chunkReads == ChunkReads::Locked || m_fd.get() < 0 || m_time >= 0) {
        return;
    }
    const Index3& C = *m_info.chunk;
    const Index3& d = m_info.dims;
    h5::ChunkIndexExpect expect;
    expect.dims = {hsize_t(d[2]), hsize_t(d[1]), hsize_t(d[0])};
    expect.chunk = {hsize_t(C[2]), hsize_t(C[1]), hsize_t(C[0])};
    expect.elementSize = dtypeSize(m_info.dtype);
    expect.filtered = !m_pipeline.empty();
    expect.maxStoredBytes = maxStoredBytes(std::size_t(C[0] * C[1] * C[2]) * expect.elementSize);
    // Quietly: whatever readChunkTable does not take, H5Dread_chunk reads correctly (and
    // reports a corrupt index as it always did).
    std::optional<h5::ChunkTable> table = h5::readChunkTable(m_dset.get(), m_fd.get(), expect);
    if (!table) {
        return;
    }
    m_chunkTable = std::move(table->chunks);
    m_keepFd = true;
    m_info.readPath = "chunks decoded by voxstream, read without the HDF5 lock";
    if (m_options.chunkReads == ChunkReads::Pread) return;
    posix::MappedFile map(m_fd.get());
    // (the table holds no address past the end of the file; checked again against the mapping)
    const bool covered = std::all_of(m_chunkTable.begin(), m_chunkTable.end(), [&](const h5::ChunkLocation& at) {
        return at.size == 0 || (at.address <= map.size() && at.size <= map.size() - at.address);
    });
    if (map && covered) {
        m_map = std::move(map);
        m_info.readPath = "chunks decoded by voxstream, read from the mapped file without the HDF5 lock";
    }
}

VolumeSource::IoCounters Hdf5VolumeSource::ioCounters() const
{
    IoCounters c;
    c.bytesRead = m_bytesRead.load();
    c.bytesDecoded = m_bytesDecoded.load();
    if (m_cache) {
        const ChunkCache::Counters k = m_cache->counters();
        c.cacheHits = k.hits;
        c.cacheMisses = k.misses;
    }
    return c;
}

void Hdf5VolumeSource::loadChunk(const Index3& ci, std::uint64_t key, ChunkCache::Bytes& decoded) const
{
    const Index3& C = *m_info.chunk;
    const std::size_t elem = dtypeSize(m_info.dtype);
    const std::size_t bytes = std::size_t(C[0] * C[1] * C[2]) * elem;
    thread_local std::vector<std::byte> raw; // reused: see h5::datasetReadChunk
    std::span<const std::byte> storedBytes;  // raw, or the chunk's bytes in the mapped file
    std::uint32_t mask = 0;
    bool stored = false;
    bool mapped = false; // storedBytes lie in m_map: the file may shrink under them (MappedFile)
    static constexpr const char* kShrank = "the file no longer holds it (truncated while open?)";
    const auto where = [&] {
        return m_info.name + ": chunk at (" + std::to_string(ci[0] * C[0]) + ", " + std::to_string(ci[1] * C[1]) + ", " +
               std::to_string(ci[2] * C[2]) + ")";
    };
    if (!m_chunkTable.empty()) {
        // The chunk's place came from the file's index at open: its bytes in the mapped file
        // (or a plain pread), no HDF5 call, no lock, so reads of different chunks run in parallel.
        pipeline::trace::ScopedSpan span("read", std::int64_t(key), 0);
        const h5::ChunkLocation& at = m_chunkTable[std::size_t(key)];
        stored = at.size != 0;
        if (stored && m_map) {
            storedBytes = m_map.bytes(at.address, at.size);
            mapped = true;
            // Its pages mapped here, so that the decode span times decoding alone.
            if (!m_map.populate(storedBytes)) throw InputError(where() + ": " + kShrank);
        } else if (stored) {
            raw.resize(at.size); // reused buffer: grows only the first times
            posix::preadAll(m_fd.get(), raw.data(), at.size, std::int64_t(at.address), where());
            storedBytes = raw;
        }
        mask = at.filterMask;
        span.setBytes(storedBytes.size());
    } else {
        pipeline::trace::ScopedSpan span("read", std::int64_t(key), 0);
        std::vector<hsize_t> offset{hsize_t(ci[2] * C[2]), hsize_t(ci[1] * C[1]), hsize_t(ci[0] * C[0])};
        // A 4-D chunk holds m_chunkSteps time steps: the one starting at or before m_time.
        if (m_time >= 0) offset.insert(offset.begin(), hsize_t(m_time) / m_chunkSteps * m_chunkSteps);
        try {
            stored = h5::datasetReadChunk(m_dset.get(), offset, raw, mask, maxStoredBytes(bytes * m_chunkSteps), m_info.name);
        } catch (const InputError&) {
            throw;
        } catch (const Error& e) {
            // HDF5 failing to read the chunk index or a chunk of a file it opened: a checksum
            // or address that does not hold is a corrupt file. Only an I/O error (HDF5 quotes
            // the errno) is a failure of the system.
            if (std::string_view(e.what()).find("errno") != std::string_view::npos) throw;
            throw InputError(std::string(e.what()) + " (corrupt file?)");
        }
        storedBytes = raw;
        span.setBytes(raw.size());
    }
    if (!stored) {
        decoded.resize(bytes); // never written: the fill value
        if (std::all_of(m_fill.begin(), m_fill.end(), [](std::byte b) { return b == std::byte{0}; })) {
            std::fill(decoded.begin(), decoded.begin() + std::ptrdiff_t(bytes), std::byte{0});
        } else { // (m_fill: one value of the dtype, elem bytes)
            for (std::size_t i = 0; i + elem <= bytes; i += elem) std::memcpy(decoded.data() + i, m_fill.data(), elem);
        }
        if (m_chunkCheck) m_chunkCheck(ci, m_info.dtype, std::span<const std::byte>(decoded.data(), bytes));
        return;
    }
    m_bytesRead.fetch_add(storedBytes.size(), std::memory_order_relaxed);
    {
        pipeline::trace::ScopedSpan span("decode", std::int64_t(key), bytes);
        try {
            if (m_pipeline.empty()) {
                if (storedBytes.size() != bytes * m_chunkSteps)
                    throw InputError("corrupt chunk: " + std::to_string(storedBytes.size()) + " bytes, expected " +
                                     std::to_string(bytes * m_chunkSteps));
                const std::size_t at = m_time < 0 ? 0 : std::size_t(std::uint64_t(m_time) % m_chunkSteps) * bytes;
                decoded.assign(storedBytes.begin() + std::ptrdiff_t(at), storedBytes.begin() + std::ptrdiff_t(at + bytes));
            } else if (m_chunkSteps == 1) {
                decoded.resize(bytes); // (no zero-filling: ChunkAllocator)
                decodeChunk(storedBytes, m_pipeline, mask, elem, bytes, std::span<std::byte>(decoded.data(), bytes));
            } else {
                // All the chunk's time steps decode (to their known size, bounded as any
                // chunk's); the one read is kept.
                thread_local std::vector<std::byte> steps;
                decodeChunk(storedBytes, m_pipeline, mask, elem, bytes * m_chunkSteps, steps);
                const std::size_t at = std::size_t(std::uint64_t(m_time) % m_chunkSteps) * bytes;
                decoded.assign(steps.begin() + std::ptrdiff_t(at), steps.begin() + std::ptrdiff_t(at + bytes));
            }
        } catch (const InputError& e) {
            if (mapped && !m_map.intact()) throw InputError(where() + ": " + kShrank); // decoded zeros, not the file
            throw InputError(where() + ": " + e.what());
        }
        if (mapped && !m_map.intact()) throw InputError(where() + ": " + kShrank);
        if (!m_nativeOrder) { // big-endian: to the host's order, as HDF5's conversion would
            for (std::size_t i = 0; i + elem <= bytes; i += elem) std::reverse(decoded.data() + i, decoded.data() + i + elem);
        }
    }
    m_bytesDecoded.fetch_add(bytes * m_chunkSteps, std::memory_order_relaxed); // (every time step of the chunk)
    // While the chunk is still in this core's cache (a check of each read box afterwards was
    // another pass over every brick, from memory); a span of its own, so that the decode
    // bound of benchmarks counts decoding alone.
    if (m_chunkCheck) {
        pipeline::trace::ScopedSpan span("check", std::int64_t(key), bytes);
        m_chunkCheck(ci, m_info.dtype, std::span<const std::byte>(decoded.data(), bytes));
    }
}

std::uint64_t Hdf5VolumeSource::chunkKey(const Index3& ci) const noexcept
{
    const Index3& C = *m_info.chunk;
    const Index3 n{(m_info.dims[0] + C[0] - 1) / C[0], (m_info.dims[1] + C[1] - 1) / C[1], 0};
    return std::uint64_t((ci[2] * n[1] + ci[1]) * n[0] + ci[0]);
}

ChunkCache::Ptr Hdf5VolumeSource::decodedChunk(const Index3& ci, bool wait) const
{
    const std::uint64_t key = chunkKey(ci);
    const auto load = [&]() -> ChunkCache::Ptr {
        std::shared_ptr<ChunkCache::Bytes> decoded = m_cache->recycled();
        loadChunk(ci, key, *decoded);
        return decoded;
    };
    return wait ? m_cache->get(key, load) : m_cache->getUnlessLoading(key, load);
}

std::vector<Index3> Hdf5VolumeSource::chunksOf(const Index3& lo, const Index3& count, bool& whole) const
{
    const Index3& C = *m_info.chunk;
    Index3 c0, c1;
    for (int a = 0; a < 3; ++a) {
        c0[a] = lo[a] / C[a];
        c1[a] = (lo[a] + count[a] - 1) / C[a];
    }
    std::vector<Index3> chunks;
    for (std::int64_t z = c0[2]; z <= c1[2]; ++z)
        for (std::int64_t y = c0[1]; y <= c1[1]; ++y)
            for (std::int64_t x = c0[0]; x <= c1[0]; ++x) chunks.push_back({x, y, z});
    // A read of exactly one whole chunk (scans, the brick writer's input) gains nothing from
    // caching it: it decodes into the thread's scratch buffer, skipping the cache's allocation,
    // zero-fill and fresh pages. Bricks read their apron from neighbouring chunks, so their
    // reads span several chunks and keep using the cache.
    whole = chunks.size() == 1;
    for (int a = 0; a < 3 && whole; ++a)
        whole = lo[a] == c0[a] * C[a] && lo[a] + count[a] == std::min((c0[a] + 1) * C[a], m_info.dims[a]);
    return chunks;
}

void Hdf5VolumeSource::prefetch(const Index3& lo, const Index3& count) const
{
    if (!m_fastPath || count[0] <= 0 || count[1] <= 0 || count[2] <= 0) return;
    for (int a = 0; a < 3; ++a)
        if (lo[a] < 0 || lo[a] + count[a] > m_info.dims[a]) return; // read() reports the box
    std::call_once(m_cacheOnce, [&] { m_cache = std::make_unique<ChunkCache>(m_cacheBytes); });
    bool whole = false;
    const std::vector<Index3> chunks = chunksOf(lo, count, whole);
    if (whole) return;
    for (const Index3& ci : chunks) {
        try {
            decodedChunk(ci, false);
        } catch (...) {
            // the read of this box meets the same error and reports it
        }
    }
}

void Hdf5VolumeSource::readStrided(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                                   BlockSink* sink) const
{
    if (!m_fastPath) {
        VolumeSource::readStrided(lo, count, dst, strideY, strideZ, sink);
        return;
    }
    for (int a = 0; a < 3; ++a) VX_CHECK(lo[a] >= 0 && count[a] >= 0 && lo[a] + count[a] <= m_info.dims[a]);
    VX_CHECK(strideY >= count[0] && strideZ >= count[1] * strideY);
    if (count[0] == 0 || count[1] == 0 || count[2] == 0) return;
    readChunked(lo, count, dst, strideY, strideZ, sink);
}

void Hdf5VolumeSource::readChunked(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                                   BlockSink* sink) const
{
    std::call_once(m_cacheOnce, [&] { m_cache = std::make_unique<ChunkCache>(m_cacheBytes); });
    const Index3& C = *m_info.chunk;
    bool wholeChunk = false;
    const std::vector<Index3> chunks = chunksOf(lo, count, wholeChunk);
    const Index3& c0 = chunks.front();
    const std::size_t elem = dtypeSize(m_info.dtype);
    // Slabs of the sink's part depth: each told while it is in cache.
    const auto slabDepth = [&](std::int64_t slices) { return sink && sink->partDepth() > 0 ? std::min(slices, sink->partDepth()) : slices; };
    if (wholeChunk) {
        thread_local ChunkCache::Bytes scratch;
        loadChunk(c0, chunkKey(c0), scratch);
        const std::int64_t depth = slabDepth(count[2]);
        for (std::int64_t z0 = 0; z0 < count[2]; z0 += depth) {
            const std::int64_t z1 = std::min(count[2], z0 + depth);
            if (sink && m_info.dtype == DType::F32 &&
                sink->copy({0, 0, z0}, {count[0], count[1], z1}, reinterpret_cast<const float*>(scratch.data()) + z0 * C[1] * C[0], C[0],
                           C[1] * C[0], dst + z0 * strideZ, strideY, strideZ))
                continue;
            for (std::int64_t z = z0; z < z1; ++z)
                for (std::int64_t y = 0; y < count[1]; ++y)
                    convertToFloat(m_info.dtype,
                                   std::span<const std::byte>(scratch.data() + ((z * C[1] + y) * C[0]) * std::int64_t(elem),
                                                              std::size_t(count[0]) * elem),
                                   std::span<float>(dst + z * strideZ + y * strideY, std::size_t(count[0])));
            if (sink) sink->written({0, 0, z0}, {count[0], count[1], z1});
        }
        return;
    }
    // Each chunk fills a disjoint part of dst, so decode and copy run in parallel. (Callers
    // that must not wait on unrelated work meanwhile isolate the call, as the CUDA batches do.)
    // A chunk that another brick's read is decoding (neighbours share their apron's chunks)
    // is left for a second pass, so that this thread first decodes and copies the others
    // rather than blocking on it.
    std::vector<unsigned char> later(chunks.size(), 0);
    const auto copyChunk = [&](std::size_t i, bool wait) {
        const Index3& ci = chunks[i];
        const ChunkCache::Ptr chunk = decodedChunk(ci, wait);
        if (!chunk) {
            later[i] = 1;
            return;
        }
        Index3 from, to; // overlap of the chunk and the box, absolute voxel indices
        for (int a = 0; a < 3; ++a) {
            from[a] = std::max(lo[a], ci[a] * C[a]);
            to[a] = std::min(lo[a] + count[a], (ci[a] + 1) * C[a]);
        }
        const std::int64_t width = to[0] - from[0];
        const std::int64_t depth = slabDepth(to[2] - from[2]);
        for (std::int64_t z0 = from[2]; z0 < to[2]; z0 += depth) {
            const std::int64_t z1 = std::min(to[2], z0 + depth);
            if (sink && m_info.dtype == DType::F32) {
                const std::int64_t src = ((z0 - ci[2] * C[2]) * C[1] + (from[1] - ci[1] * C[1])) * C[0] + (from[0] - ci[0] * C[0]);
                const std::int64_t out = (z0 - lo[2]) * strideZ + (from[1] - lo[1]) * strideY + (from[0] - lo[0]);
                if (sink->copy({from[0] - lo[0], from[1] - lo[1], z0 - lo[2]}, {to[0] - lo[0], to[1] - lo[1], z1 - lo[2]},
                               reinterpret_cast<const float*>(chunk->data()) + src, C[0], C[1] * C[0], dst + out, strideY, strideZ))
                    continue;
            }
            for (std::int64_t z = z0; z < z1; ++z)
                for (std::int64_t y = from[1]; y < to[1]; ++y) {
                    const std::int64_t src = ((z - ci[2] * C[2]) * C[1] + (y - ci[1] * C[1])) * C[0] + (from[0] - ci[0] * C[0]);
                    const std::int64_t out = (z - lo[2]) * strideZ + (y - lo[1]) * strideY + (from[0] - lo[0]);
                    convertToFloat(m_info.dtype, std::span<const std::byte>(chunk->data() + src * std::int64_t(elem), std::size_t(width) * elem),
                                   std::span<float>(dst + out, std::size_t(width)));
                }
            if (sink) sink->written({from[0] - lo[0], from[1] - lo[1], z0 - lo[2]}, {to[0] - lo[0], to[1] - lo[1], z1 - lo[2]});
        }
    };
    tbb::parallel_for(std::size_t(0), chunks.size(), [&](std::size_t i) { copyChunk(i, false); });
    std::vector<std::size_t> waited;
    for (std::size_t i = 0; i < chunks.size(); ++i)
        if (later[i]) waited.push_back(i);
    if (!waited.empty()) {
        pipeline::trace::ScopedSpan span("chunk-wait", -1, waited.size());
        tbb::parallel_for(std::size_t(0), waited.size(), [&](std::size_t k) { copyChunk(waited[k], true); });
    }
}


} // namespace vx::storage::detail
