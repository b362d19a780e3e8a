// NRRD back-end (http://teem.sourceforge.net/nrrd/format.html): attached (.nrrd) and
// detached (.nhdr + data file) headers, 3-D scalar volumes, raw or gzip encoding.
//
// Raw data is read with pread, row runs at a time, like the raw back-end: thread-safe, no lock.
// Gzip data cannot be seeked. Instead of inflating the whole payload into memory (which would
// break out-of-core for large files), reads stream through a small pool of zlib decoders, each
// positioned somewhere in the decompressed payload. A read takes the idle decoder positioned
// furthest at or before its first byte, or starts a fresh one from the beginning of the
// payload. Cost: a read at decompressed offset o inflates from that decoder's position to o,
// and a box inflates every byte between its first and last voxel.
//  - Reads in increasing z order (writers converting the volume, value scans, whole-volume
//    slabs per thread) are linear overall: about one inflate of the payload.
//  - A brick (a box narrower than the volume) still inflates all of its z-layer's bytes, so
//    reading a layer of N bricks inflates that layer N times; with more than kMaxGzipDecoders
//    bricks per layer, or in random order, reads also restart from the start of the payload.
//    So bricked reads of a gzip NRRD cost about (bricks per layer) times a linear scan, and
//    far more than the same reads of a raw one: for out-of-core rendering, convert it once
//    (an HDF5 or brick-store writer reads it in z order) or let the renderer hold it in memory.
#include <zlib.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <bit>
#include <cctype>
#include <cerrno>
#include <condition_variable>
#include <cstring>
#include <filesystem>
#include <istream>
#include <limits>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <utility>
#include <vector>

#include "pipeline/error.hpp"
#include "pipeline/trace.hpp"
#include "storage/dense_box.hpp"
#include "storage/dtype.hpp"
#include "storage/posix_file.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::detail {

namespace fs = std::filesystem;

namespace {

constexpr std::size_t kGzipInputBytes = 64u << 10; ///< compressed bytes per pread
constexpr std::size_t kGzipSkipBytes = 64u << 10;  ///< scratch for inflating bytes nobody wants
/// Decoders per gzip volume, created as needed (about 170 KiB each). Idle decoders act as
/// checkpoints: any read pattern made of up to this many increasing sequences is linear,
/// e.g. bricks read layer by layer with up to this many bricks per z-layer.
constexpr std::size_t kMaxGzipDecoders = 32;

using Encoding = NrrdEncoding;
using posix::Fd;
using posix::preadAll;
using posix::preadSome;

// ---- zlib: thin checked wrappers (STYLE.md habit 5) ----

void zInflateInit(z_stream& z, const std::string& what)
{
    z = z_stream{};
    // 15 + 32: the largest window, gzip or zlib header detected automatically.
    const int rc = ::inflateInit2(&z, 15 + 32);
    if (rc == Z_MEM_ERROR) {
        throw std::bad_alloc();
    }
    if (rc != Z_OK) {
        throw Error(what + ": inflateInit2 failed (zlib " + std::to_string(rc) + ")");
    }
}

void zInflateEndNothrow(z_stream& z) noexcept
{
    ::inflateEnd(&z); // only fails for a stream never initialized, which we never pass
}

/// One zlib decoder positioned at pos() of the decompressed data, which starts at
/// compressed byte `begin` of the file and may span several gzip members. Not thread-safe:
/// the pool hands each to one reader at a time.
/// Integrity: a read that reaches the last payload byte also checks the stream's CRC/Adler
/// trailer; bytes read before that are checked only by inflate's own consistency checks.
class GzipCursor {
public:
    /// [begin, end): the compressed bytes; total: decompressed bytes the reader needs.
    GzipCursor(int fd, std::int64_t begin, std::int64_t end, std::int64_t total, std::string what,
               std::atomic<std::uint64_t>* bytesRead)
        : m_fd(fd), m_begin(begin), m_end(end), m_total(total), m_what(std::move(what)), m_bytesRead(bytesRead),
          m_in(kGzipInputBytes)
    {
        zInflateInit(m_z, m_what);
        m_inPos = m_begin;
    }
    GzipCursor(const GzipCursor&) = delete;
    GzipCursor& operator=(const GzipCursor&) = delete;
    ~GzipCursor() { zInflateEndNothrow(m_z); }

    /// Decompressed bytes delivered so far; -1 after an error (the next seek restarts).
    std::int64_t pos() const noexcept { return m_pos; }

    /// Moves to decompressed offset, restarting from the beginning when it lies behind.
    void seek(std::int64_t offset)
    {
        VX_CHECK(offset >= 0 && offset <= m_total);
        if (m_pos < 0 || offset < m_pos) {
            restart();
        }
        if (m_skip.empty() && m_pos < offset) {
            m_skip.resize(kGzipSkipBytes);
        }
        while (m_pos < offset) {
            const std::size_t n = static_cast<std::size_t>(std::min<std::int64_t>(offset - m_pos, kGzipSkipBytes));
            inflateInto(m_skip.data(), n);
        }
    }

    /// The next dst.size() decompressed bytes.
    /// @throw vx::InputError when the data is corrupt or ends early, vx::Error on I/O failure.
    void read(std::span<std::byte> dst)
    {
        VX_CHECK(m_pos >= 0 && m_pos + static_cast<std::int64_t>(dst.size()) <= m_total);
        inflateInto(dst.data(), dst.size());
        if (m_pos == m_total) {
            verifyTrailer();
        }
    }

private:
    void restart()
    {
        if (::inflateReset(&m_z) != Z_OK) { // fails only for a broken stream: start a fresh one
            zInflateEndNothrow(m_z);
            zInflateInit(m_z, m_what);
        }
        m_z.next_in = nullptr;
        m_z.avail_in = 0;
        m_inPos = m_begin;
        m_pos = 0;
        m_memberEnded = false;
    }

    /// More compressed input; false at the end of the file.
    bool refill()
    {
        const std::size_t want =
            static_cast<std::size_t>(std::min<std::int64_t>(m_end - m_inPos, static_cast<std::int64_t>(m_in.size())));
        const std::size_t got = want == 0 ? 0 : preadSome(m_fd, m_in.data(), want, m_inPos, m_what);
        m_bytesRead->fetch_add(got, std::memory_order_relaxed);
        m_inPos += static_cast<std::int64_t>(got);
        m_z.next_in = m_in.data();
        m_z.avail_in = static_cast<uInt>(got);
        return got > 0;
    }

    [[noreturn]] void throwCorrupt(std::int64_t at) const
    {
        throw InputError(m_what + ": corrupt gzip data near decompressed byte " + std::to_string(at) +
                         (m_z.msg ? std::string(" (") + m_z.msg + ")" : std::string()));
    }

    void inflateInto(std::byte* dst, std::size_t n)
    {
        const std::int64_t start = m_pos;
        m_pos = -1; // broken until this call completes
        std::size_t done = 0;
        while (done < n) {
            if (m_memberEnded) {
                // Concatenated gzip members continue the data; anything else after the end
                // shows up as a header error from the next inflate call.
                if (::inflateReset(&m_z) != Z_OK) {
                    throw Error(m_what + ": inflateReset failed");
                }
                m_memberEnded = false;
            }
            if (m_z.avail_in == 0 && !refill()) {
                throw InputError(m_what + ": gzip data ends after " +
                                 std::to_string(start + static_cast<std::int64_t>(done)) +
                                 " decompressed bytes (truncated?)");
            }
            const std::size_t chunk = std::min<std::size_t>(n - done, 1u << 30);
            m_z.next_out = reinterpret_cast<Bytef*>(dst + done);
            m_z.avail_out = static_cast<uInt>(chunk);
            const int rc = ::inflate(&m_z, Z_NO_FLUSH);
            done += chunk - m_z.avail_out;
            if (rc == Z_STREAM_END) {
                m_memberEnded = true;
            } else if (rc == Z_MEM_ERROR) {
                throw std::bad_alloc();
            } else if (rc == Z_DATA_ERROR || rc == Z_NEED_DICT) {
                throwCorrupt(start + static_cast<std::int64_t>(done));
            } else if (rc != Z_OK && rc != Z_BUF_ERROR) {
                throw Error(m_what + ": inflate failed (zlib " + std::to_string(rc) + ")");
            }
        }
        m_pos = start + static_cast<std::int64_t>(n);
    }

    /// Runs inflate without output space until the member ends, which checks its CRC (gzip)
    /// or Adler-32 (zlib) trailer; more data than the payload is an error too.
    void verifyTrailer()
    {
        const std::int64_t at = m_pos;
        m_pos = -1;
        unsigned char none = 0;
        while (!m_memberEnded) {
            if (m_z.avail_in == 0 && !refill()) {
                throw InputError(m_what + ": gzip data ends before its checksum (truncated?)");
            }
            m_z.next_out = &none;
            m_z.avail_out = 0;
            const int rc = ::inflate(&m_z, Z_NO_FLUSH);
            if (rc == Z_STREAM_END) {
                m_memberEnded = true;
            } else if (rc == Z_DATA_ERROR || rc == Z_NEED_DICT) {
                throwCorrupt(at);
            } else if (rc == Z_BUF_ERROR && m_z.avail_in > 0) {
                // Wants output space: the stream holds more than the header describes. Corrupt
                // bytes decode so (a flipped gzip member passed unnoticed, tests/hostile), and
                // so do wrong sizes: either way the voxels read are not the file's.
                throw InputError(m_what + ": gzip data holds more than the " + std::to_string(m_total) +
                                 " bytes the header describes (corrupt, or wrong sizes/type?)");
            } else if (rc != Z_OK && rc != Z_BUF_ERROR) {
                throw Error(m_what + ": inflate failed (zlib " + std::to_string(rc) + ")");
            }
        }
        m_pos = at;
    }

    int m_fd;
    std::int64_t m_begin;
    std::int64_t m_end;
    std::int64_t m_total;
    std::string m_what;
    z_stream m_z{};
    std::atomic<std::uint64_t>* m_bytesRead; ///< the volume's count of compressed bytes read
    std::vector<unsigned char> m_in;
    std::vector<std::byte> m_skip; ///< scratch for bytes skipped over, allocated on first skip
    std::int64_t m_inPos = 0;
    std::int64_t m_pos = 0;
    bool m_memberEnded = false;
};

/// Decoders shared by concurrent readers: each lease holds one exclusively; the pool mutex is
/// held only while choosing, never while inflating.
class GzipPool {
public:
    GzipPool(int fd, std::int64_t begin, std::int64_t end, std::int64_t total, std::string what,
             std::atomic<std::uint64_t>* bytesRead)
        : m_fd(fd), m_begin(begin), m_end(end), m_total(total), m_what(std::move(what)), m_bytesRead(bytesRead)
    {
    }

    /// One decoder held exclusively until the lease ends (returned by value: guaranteed elision).
    class Lease {
    public:
        Lease(GzipPool& pool, std::size_t slot, GzipCursor* cursor) noexcept
            : m_pool(pool), m_slot(slot), m_cursor(cursor)
        {
        }
        Lease(const Lease&) = delete;
        Lease& operator=(const Lease&) = delete;
        ~Lease() { m_pool.release(m_slot); }
        GzipCursor* operator->() const noexcept { return m_cursor; }

    private:
        GzipPool& m_pool;
        std::size_t m_slot;
        GzipCursor* m_cursor; ///< taken under the pool mutex; the cursor itself never moves
    };

    /// The idle decoder best placed to reach offset: furthest at or before it, else a new one
    /// while fewer than kMaxGzipDecoders exist, else the least recently used (it restarts).
    /// Waits while every decoder is busy.
    Lease acquire(std::int64_t offset)
    {
        std::unique_lock lock(m_mutex);
        for (;;) {
            std::optional<std::size_t> best, lru;
            for (std::size_t i = 0; i < m_slots.size(); ++i) {
                const Slot& s = m_slots[i];
                if (s.busy) {
                    continue;
                }
                const std::int64_t p = s.cursor->pos();
                if (p >= 0 && p <= offset && (!best || p > m_slots[*best].cursor->pos())) {
                    best = i;
                }
                if (!lru || s.lastUse < m_slots[*lru].lastUse) {
                    lru = i;
                }
            }
            if (!best && m_slots.size() < kMaxGzipDecoders) {
                m_slots.push_back(Slot{std::make_unique<GzipCursor>(m_fd, m_begin, m_end, m_total, m_what, m_bytesRead)});
                best = m_slots.size() - 1;
            }
            if (!best) {
                best = lru;
            }
            if (best) {
                m_slots[*best].busy = true;
                return Lease(*this, *best, m_slots[*best].cursor.get());
            }
            m_idle.wait(lock);
        }
    }

private:
    struct Slot {
        std::unique_ptr<GzipCursor> cursor;
        bool busy = false;
        std::uint64_t lastUse = 0;
    };

    void release(std::size_t slot) noexcept
    {
        {
            std::lock_guard lock(m_mutex);
            m_slots[slot].busy = false;
            m_slots[slot].lastUse = ++m_tick;
        }
        m_idle.notify_one();
    }

    int m_fd;
    std::int64_t m_begin;
    std::int64_t m_end;
    std::int64_t m_total;
    std::string m_what;
    std::mutex m_mutex; ///< guards m_slots (not the cursors' contents) and m_tick
    std::atomic<std::uint64_t>* m_bytesRead;
    std::condition_variable m_idle;
    std::vector<Slot> m_slots;
    std::uint64_t m_tick = 0;
};

// ---------------------------------------------------------------------------------------------

class NrrdVolumeSource final : public VolumeSource {
public:
    NrrdVolumeSource(const fs::path& headerPath, const std::string& name, const OpenOptions& options);

    const VolumeInfo& info() const noexcept override { return m_info; }
    void read(const Index3& lo, const Index3& count, std::span<float> dst) const override;

private:
    VolumeInfo m_info;
    std::string m_dataName; ///< the file holding the data, for messages
    Fd m_fd;
    bool m_swap = false;
    Encoding m_encoding = Encoding::Raw;
    std::int64_t m_dataStart = 0;          ///< raw: file offset of voxel 0; gzip: of the compressed data
    std::int64_t m_skip = 0;               ///< gzip: decompressed bytes before voxel 0
    std::unique_ptr<GzipPool> m_gzip;      ///< gzip only
    std::array<bool, 3> m_flip{};          ///< axes stored back to front (negative space direction)
    mutable std::atomic<std::uint64_t> m_bytesRead{0}, m_bytesDecoded{0};

    void readStored(const Index3& lo, const Index3& count, std::span<float> dst) const;

public:
    IoCounters ioCounters() const override { return {m_bytesRead.load(), m_bytesDecoded.load(), 0, 0}; }
};

/// File offset after skipping `lines` newline-terminated lines from offset.
std::int64_t skipLines(int fd, std::int64_t offset, std::int64_t lines, std::int64_t fileSize, const std::string& what)
{
    std::vector<char> buf(64u << 10);
    while (lines > 0) {
        const std::size_t got = preadSome(fd, buf.data(), buf.size(), offset, what);
        if (got == 0) {
            throw InputError(what + ": file ends within the lines 'line skip' skips");
        }
        std::size_t i = 0;
        for (; i < got && lines > 0; ++i) {
            if (buf[i] == '\n') {
                --lines;
            }
        }
        offset += static_cast<std::int64_t>(i);
    }
    return std::min(offset, fileSize);
}

NrrdVolumeSource::NrrdVolumeSource(const fs::path& headerPath, const std::string& name, const OpenOptions& options)
{
    std::string ext = headerPath.extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
    posix::InputFile header = posix::openInput(headerPath);
    NrrdHeader h;
    {
        posix::FdStreamBuf buffer(header.fd.get());
        std::istream in(&buffer);
        h = parseNrrdHeader(in, headerPath, ext == ".nhdr");
    }
    m_info.name = name;
    m_info.format = "nrrd";
    m_info.dims = *h.sizes;
    m_info.dtype = *h.dtype;
    m_info.spacing = h.directions ? *h.directions : h.spacings.value_or(Vec3d{1.0, 1.0, 1.0});
    m_info.origin = h.origin;
    for (std::size_t a = 0; a < 3; ++a) m_flip[a] = m_info.spacing[a] < 0;
    m_info = unflipped(m_info);
    m_encoding = *h.encoding;
    if (m_encoding == Encoding::Gzip) {
        m_info.filters.push_back("gzip");
    }
    m_swap = dtypeSize(m_info.dtype) > 1 && *h.endian != std::endian::native;
    const std::int64_t count = checkedVoxelCount(m_info.dims, m_info.dtype, h.what); // checked by parseNrrdHeader
    const std::int64_t payload = count * static_cast<std::int64_t>(dtypeSize(m_info.dtype));

    const fs::path dataPath = h.dataName ? referencedFile(headerPath, *h.dataName, options.allowExternalFiles) : headerPath;
    m_dataName = dataPath.string();
    m_info.files = {headerPath.string(), m_dataName};
    posix::InputFile data = h.dataName ? posix::openInput(dataPath, " (the data file " + h.what + " names)") : std::move(header);
    m_fd = std::move(data.fd);
    const std::int64_t fileSize = data.size;
    std::int64_t start = h.dataFile ? 0 : h.headerEnd;
    start = skipLines(m_fd.get(), start, h.lineSkip, fileSize, m_dataName);
    const std::string described = " for " + dimsText(m_info.dims) + " " + std::string(dtypeName(m_info.dtype)) +
                                  (h.dataFile ? " (header " + h.what + ")" : std::string());

    if (m_encoding == Encoding::Raw) {
        if (h.byteSkip == -1) {
            if (fileSize - start < payload) {
                throw InputError(m_dataName + ": truncated: " + std::to_string(fileSize - start) +
                                 " bytes of data, expected " + std::to_string(payload) + described);
            }
            start = fileSize - payload;
        } else {
            if (h.byteSkip > fileSize - start) { // compared, not added: a skip near 2^63 would overflow
                throw InputError(m_dataName + ": 'byte skip: " + std::to_string(h.byteSkip) + "' skips past the end of the file");
            }
            start += h.byteSkip;
        }
        if (fileSize - start != payload) {
            throw InputError(m_dataName + ": " + std::to_string(std::max<std::int64_t>(0, fileSize - start)) +
                             " bytes of data" + (fileSize - start < payload ? " (truncated)" : "") + ", expected " +
                             std::to_string(payload) + described);
        }
        m_dataStart = start;
        return;
    }

    // gzip: check the framing now so that a wrong or truncated file fails at open, not mid-render.
    m_dataStart = start;
    m_skip = h.byteSkip;
    if (m_skip > std::numeric_limits<std::int64_t>::max() - payload) {
        throw InputError(m_dataName + ": 'byte skip: " + std::to_string(m_skip) + "' is too large");
    }
    const std::int64_t compressed = fileSize - start;
    if (compressed < 2) {
        throw InputError(m_dataName + ": no gzip data after the header (truncated?)");
    }
    unsigned char head[2] = {};
    preadAll(m_fd.get(), head, 2, start, m_dataName);
    const bool gzipMagic = head[0] == 0x1f && head[1] == 0x8b;
    const bool zlibHeader = (head[0] & 0x0f) == 8 && ((head[0] << 8) | head[1]) % 31 == 0;
    if (!gzipMagic && !zlibHeader) {
        throw InputError(m_dataName + ": encoding is gzip but the data is not gzip-compressed");
    }
    if (gzipMagic) {
        // A gzip trailer ends with the decompressed size mod 2^32 (of the last member: NRRD
        // writers write one). A mismatch means truncation or wrong sizes/type.
        unsigned char isize[4] = {};
        if (compressed < 18) {
            throw InputError(m_dataName + ": gzip data is truncated (" + std::to_string(compressed) + " bytes)");
        }
        preadAll(m_fd.get(), isize, 4, fileSize - 4, m_dataName);
        const std::uint32_t stored = static_cast<std::uint32_t>(isize[0]) | static_cast<std::uint32_t>(isize[1]) << 8 |
                                     static_cast<std::uint32_t>(isize[2]) << 16 |
                                     static_cast<std::uint32_t>(isize[3]) << 24;
        const auto expected = static_cast<std::uint32_t>(static_cast<std::uint64_t>(payload + m_skip) & 0xffffffffu);
        if (stored != expected) {
            throw InputError(m_dataName + ": gzip data decompresses to " + std::to_string(stored) +
                             " bytes (mod 2^32), expected " + std::to_string(payload + m_skip) + described +
                             " (truncated, or wrong sizes/type?)");
        }
    }
    m_gzip = std::make_unique<GzipPool>(m_fd.get(), start, fileSize, m_skip + payload, m_dataName, &m_bytesRead);
}

void NrrdVolumeSource::read(const Index3& lo, const Index3& count, std::span<float> dst) const
{
    pipeline::trace::ScopedSpan span("read", -1, dst.size() * dtypeSize(m_info.dtype));
    if (!detail::checkReadBox(m_info, lo, count, dst)) {
        return;
    }
    if (!m_flip[0] && !m_flip[1] && !m_flip[2]) {
        readStored(lo, count, dst);
        return;
    }
    // The mirrored box as stored, then reversed along each flipped axis.
    Index3 stored = lo;
    for (std::size_t a = 0; a < 3; ++a)
        if (m_flip[a]) stored[a] = m_info.dims[a] - lo[a] - count[a];
    readStored(stored, count, dst);
    const std::int64_t nx = count[0], ny = count[1], nz = count[2];
    float* v = dst.data();
    if (m_flip[0])
        for (std::int64_t r = 0; r < ny * nz; ++r) std::reverse(v + r * nx, v + (r + 1) * nx);
    if (m_flip[1])
        for (std::int64_t z = 0; z < nz; ++z)
            for (std::int64_t y = 0; y < ny / 2; ++y)
                std::swap_ranges(v + (z * ny + y) * nx, v + (z * ny + y + 1) * nx, v + (z * ny + ny - 1 - y) * nx);
    if (m_flip[2])
        for (std::int64_t z = 0; z < nz / 2; ++z)
            std::swap_ranges(v + z * ny * nx, v + (z + 1) * ny * nx, v + (nz - 1 - z) * ny * nx);
}

void NrrdVolumeSource::readStored(const Index3& lo, const Index3& count, std::span<float> dst) const
{
    if (m_encoding == Encoding::Raw) {
        readDenseBox(m_info.dims, m_info.dtype, m_swap, lo, count, dst, [&](std::int64_t offset, std::span<std::byte> bytes) {
            preadAll(m_fd.get(), bytes.data(), bytes.size(), m_dataStart + offset, m_dataName);
            m_bytesRead.fetch_add(bytes.size(), std::memory_order_relaxed);
            m_bytesDecoded.fetch_add(bytes.size(), std::memory_order_relaxed);
        });
        return;
    }
    const Index3& d = m_info.dims;
    const std::int64_t first = ((lo[2] * d[1] + lo[1]) * d[0] + lo[0]) * static_cast<std::int64_t>(dtypeSize(m_info.dtype));
    const GzipPool::Lease cursor = m_gzip->acquire(m_skip + first);
    readDenseBox(m_info.dims, m_info.dtype, m_swap, lo, count, dst, [&](std::int64_t offset, std::span<std::byte> bytes) {
        cursor->seek(m_skip + offset);
        cursor->read(bytes);
        m_bytesDecoded.fetch_add(bytes.size(), std::memory_order_relaxed);
    });
}

} // namespace

std::unique_ptr<VolumeSource> openNrrdVolume(const std::string& path, const std::string& name, const OpenOptions& options)
{
    return std::make_unique<NrrdVolumeSource>(fs::path(path), name, options);
}

} // namespace vx::storage::detail

