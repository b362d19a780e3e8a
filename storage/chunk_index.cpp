// A dataset's chunk index read from the file (see chunk_index.hpp). Layouts follow the HDF5
// File Format Specification v3: "Version 2 Object Header", "Data Layout Message" (version 4),
// "Fixed Array Header", "Fixed Array Data Block". Every structure read here is checked
// (signature, version, lookup3 checksum, sizes against what the dataset needs, addresses
// against the file's size); a check that fails means "do not use", never an error.
#include "storage/chunk_index.hpp"

#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <algorithm>
#include <deque>
#include <span>

#include "storage/hdf5_util.hpp"

namespace vx::storage::h5 {

// ---- lookup3 ---------------------------------------------------------------------------------

namespace {

constexpr std::uint32_t rot(std::uint32_t x, int k) noexcept { return (x << k) | (x >> (32 - k)); }

} // namespace

std::uint32_t lookup3(const void* data, std::size_t n, std::uint32_t initval) noexcept
{
    const auto* k = static_cast<const std::uint8_t*>(data);
    std::uint32_t a, b, c;
    a = b = c = 0xdeadbeefu + static_cast<std::uint32_t>(n) + initval;
    const auto word = [](const std::uint8_t* p) {
        return std::uint32_t(p[0]) | std::uint32_t(p[1]) << 8 | std::uint32_t(p[2]) << 16 | std::uint32_t(p[3]) << 24;
    };
    while (n > 12) {
        a += word(k);
        b += word(k + 4);
        c += word(k + 8);
        // mix(a, b, c)
        a -= c; a ^= rot(c, 4);  c += b;
        b -= a; b ^= rot(a, 6);  a += c;
        c -= b; c ^= rot(b, 8);  b += a;
        a -= c; a ^= rot(c, 16); c += b;
        b -= a; b ^= rot(a, 19); a += c;
        c -= b; c ^= rot(b, 4);  b += a;
        n -= 12;
        k += 12;
    }
    if (n == 0) return c; // the empty tail: no final mixing (hashlittle's "case 0")
    // The last 1..12 bytes, each added at its place in a, b or c (hashlittle's fall-through switch).
    std::uint32_t* words[3] = {&a, &b, &c};
    for (std::size_t i = 0; i < n; ++i) *words[i / 4] += std::uint32_t(k[i]) << (8 * (i % 4));
    // final(a, b, c)
    c ^= b; c -= rot(b, 14);
    a ^= c; a -= rot(c, 11);
    b ^= a; b -= rot(a, 25);
    c ^= b; c -= rot(b, 16);
    a ^= c; a -= rot(c, 4);
    b ^= a; b -= rot(a, 14);
    c ^= b; c -= rot(b, 24);
    return c;
}

// ---- the file ---------------------------------------------------------------------------------

namespace {

/// Why the index is not used: thrown inside this file only, caught by readChunkTable.
struct NotUsable {
    std::string why;
};

[[noreturn]] void notUsable(std::string why) { throw NotUsable{std::move(why)}; }

constexpr std::uint64_t kUndefined = ~std::uint64_t(0);
constexpr std::size_t kMaxHeaderBlock = std::size_t(1) << 24; ///< object header chunks HDF5 writes are far smaller
constexpr int kMaxHeaderBlocks = 4096;                         ///< continuation blocks followed (a loop ends here)

std::uint64_t decodeLe(const std::uint8_t* p, std::size_t n) noexcept
{
    std::uint64_t v = 0;
    for (std::size_t i = n; i-- > 0;) v = v << 8 | p[i];
    return v;
}

/// The file as HDF5 addresses it: offsets relative to the base address (the userblock size),
/// widths of offsets and lengths from the superblock.
class FileView {
public:
    FileView(int fd, std::uint64_t base, std::size_t sizeofAddr, std::size_t sizeofSize)
        : m_fd(fd), m_base(base), m_addr(sizeofAddr), m_size(sizeofSize)
    {
        struct stat st {};
        if (::fstat(fd, &st) != 0) notUsable(std::string("fstat failed: ") + std::strerror(errno));
        m_fileSize = static_cast<std::uint64_t>(st.st_size);
    }

    std::size_t sizeofAddr() const noexcept { return m_addr; }
    std::size_t sizeofSize() const noexcept { return m_size; }
    std::uint64_t fileSize() const noexcept { return m_fileSize; }
    std::uint64_t base() const noexcept { return m_base; }

    /// True when [base + addr, base + addr + n) lies inside the file.
    bool inside(std::uint64_t addr, std::uint64_t n) const noexcept
    {
        return addr <= m_fileSize && m_base <= m_fileSize - addr && n <= m_fileSize - addr - m_base;
    }

    std::vector<std::uint8_t> read(std::uint64_t addr, std::size_t n, const char* what) const
    {
        if (addr == kUndefined || !inside(addr, n)) notUsable(std::string(what) + " lies past the end of the file");
        std::vector<std::uint8_t> bytes(n);
        std::size_t done = 0;
        while (done < n) {
            const ssize_t got = ::pread(m_fd, bytes.data() + done, n - done, static_cast<off_t>(m_base + addr + done));
            if (got < 0 && errno == EINTR) continue;
            if (got <= 0) notUsable(std::string("cannot read the ") + what);
            done += static_cast<std::size_t>(got);
        }
        return bytes;
    }

    /// An address field: all 0xff bytes is HDF5's undefined address.
    std::uint64_t addr(const std::uint8_t*& p) const noexcept
    {
        bool undefined = true;
        for (std::size_t i = 0; i < m_addr; ++i) undefined = undefined && p[i] == 0xff;
        const std::uint64_t v = undefined ? kUndefined : decodeLe(p, m_addr);
        p += m_addr;
        return v;
    }
    std::uint64_t length(const std::uint8_t*& p) const noexcept
    {
        const std::uint64_t v = decodeLe(p, m_size);
        p += m_size;
        return v;
    }

private:
    int m_fd;
    std::uint64_t m_base;
    std::size_t m_addr, m_size;
    std::uint64_t m_fileSize = 0;
};

/// Checks the lookup3 checksum in the last 4 bytes of block against the bytes before them.
void checkChecksum(std::span<const std::uint8_t> block, const char* what)
{
    if (block.size() < 4) notUsable(std::string(what) + " is too short");
    const std::size_t n = block.size() - 4;
    if (lookup3(block.data(), n) != std::uint32_t(decodeLe(block.data() + n, 4)))
        notUsable(std::string(what) + " fails its checksum");
}

/// The body of the dataset's Data Layout message, from its version 2 object header (following
/// continuation messages into OCHK blocks).
std::vector<std::uint8_t> layoutMessage(const FileView& file, std::uint64_t headerAddr)
{
    const std::vector<std::uint8_t> start = file.read(headerAddr, 6, "object header");
    if (std::memcmp(start.data(), "OHDR", 4) != 0) {
        notUsable(start[0] == 1 ? "object header version 1 (a file written for HDF5 1.8 or earlier)"
                                : "no object header signature");
    }
    if (start[4] != 2) notUsable("object header version " + std::to_string(start[4]));
    const unsigned flags = start[5];
    if (flags & 0xc0) notUsable("unknown object header flags");
    const std::size_t sizeWidth = std::size_t(1) << (flags & 3);
    const std::size_t prefix = 6 + ((flags & 0x20) ? 16 : 0) + ((flags & 0x10) ? 4 : 0) + sizeWidth;
    const std::size_t msgHeader = 4 + ((flags & 0x04) ? 2 : 0);
    const std::vector<std::uint8_t> head = file.read(headerAddr, prefix, "object header");
    const std::uint64_t chunk0 = decodeLe(head.data() + prefix - sizeWidth, sizeWidth);
    if (chunk0 > kMaxHeaderBlock) notUsable("object header chunk of " + std::to_string(chunk0) + " bytes");

    struct Block {
        std::uint64_t addr;
        std::uint64_t size;
        bool first;
    };
    std::deque<Block> blocks{{headerAddr, prefix + chunk0 + 4, true}};
    std::optional<std::vector<std::uint8_t>> layout;
    for (int n = 0; !blocks.empty(); ++n) {
        if (n == kMaxHeaderBlocks) notUsable("too many object header continuation blocks");
        const Block block = blocks.front();
        blocks.pop_front();
        if (block.size > kMaxHeaderBlock || block.size < 8) notUsable("object header block of a bad size");
        const std::vector<std::uint8_t> bytes = file.read(block.addr, std::size_t(block.size), "object header");
        checkChecksum(bytes, "object header");
        std::size_t pos = prefix;
        if (!block.first) {
            if (std::memcmp(bytes.data(), "OCHK", 4) != 0) notUsable("object header continuation without its signature");
            pos = 4;
        }
        const std::size_t end = bytes.size() - 4;
        while (pos + msgHeader <= end) { // what is left below a message header is a gap
            const unsigned type = bytes[pos];
            const std::size_t size = std::size_t(decodeLe(&bytes[pos + 1], 2));
            const unsigned msgFlags = bytes[pos + 3];
            pos += msgHeader;
            if (size > end - pos) notUsable("object header message runs past its block");
            const std::uint8_t* p = &bytes[pos];
            if (type == 0x10) { // continuation: where the next block is
                if (size < file.sizeofAddr() + file.sizeofSize()) notUsable("short continuation message");
                const std::uint64_t addr = file.addr(p);
                const std::uint64_t length = file.length(p);
                blocks.push_back({addr, length, false});
            } else if (type == 0x08) {
                if (layout) notUsable("two data layout messages");
                if (msgFlags & 0x02) notUsable("shared data layout message");
                layout.emplace(p, p + size);
            }
            pos += size;
        }
    }
    if (!layout) notUsable("no data layout message");
    return *layout;
}

std::uint64_t chunkCount(const ChunkIndexExpect& e)
{
    std::uint64_t n = 1;
    for (std::size_t d = 0; d < e.dims.size(); ++d) {
        const std::uint64_t along = (e.dims[d] + e.chunk[d] - 1) / e.chunk[d];
        if (along != 0 && n > kMaxTableChunks / along) notUsable("more than " + std::to_string(kMaxTableChunks) + " chunks");
        n *= along;
    }
    return n;
}

std::uint64_t chunkBytes(const ChunkIndexExpect& e)
{
    std::uint64_t n = e.elementSize;
    for (hsize_t c : e.chunk) n *= c;
    return n;
}

/// A chunk as the index gives it (address relative to the base), checked against the file.
ChunkLocation locate(const FileView& file, const ChunkIndexExpect& e, std::uint64_t addr, std::uint64_t size,
                     std::uint32_t mask)
{
    if (addr == kUndefined) return {}; // never written
    if (size == 0) notUsable("a chunk with an address and no bytes");
    if (size > e.maxStoredBytes) notUsable("a chunk of " + std::to_string(size) + " stored bytes, more than it may take");
    if (!file.inside(addr, size)) notUsable("a chunk that lies past the end of the file");
    return {file.base() + addr, static_cast<std::uint32_t>(size), mask};
}

/// The Fixed Array header at addr and its data block (paged or not) into table.chunks.
void readFixedArray(const FileView& file, const ChunkIndexExpect& e, std::uint64_t addr, unsigned pageBits,
                    ChunkTable& table)
{
    const std::size_t sa = file.sizeofAddr();
    const std::vector<std::uint8_t> hdr = file.read(addr, 8 + file.sizeofSize() + sa + 4, "fixed array header");
    if (std::memcmp(hdr.data(), "FAHD", 4) != 0) notUsable("no fixed array header signature");
    checkChecksum(hdr, "fixed array header");
    if (hdr[4] != 0) notUsable("fixed array header version " + std::to_string(hdr[4]));
    const unsigned client = hdr[5];
    const std::size_t entry = hdr[6];
    if (client != (e.filtered ? 1u : 0u)) notUsable("fixed array of chunks " + std::string(client ? "" : "un") + "filtered, unlike the dataset");
    // Filtered entries: address, stored size (1..8 bytes), filter mask (4 bytes).
    if (e.filtered ? (entry <= sa + 4 || entry > sa + 12) : entry != sa) notUsable("fixed array entries of a bad size");
    if (hdr[7] != pageBits) notUsable("fixed array page bits unlike the layout message's");
    const std::uint8_t* p = hdr.data() + 8;
    const std::uint64_t nelmts = file.length(p);
    const std::uint64_t dblk = file.addr(p);
    if (nelmts != table.chunks.size()) notUsable("fixed array of " + std::to_string(nelmts) + " entries, the dataset has " + std::to_string(table.chunks.size()) + " chunks");
    if (dblk == kUndefined) return; // no chunk written yet
    table.dataBlockAddress = file.base() + dblk;

    const std::uint64_t full = chunkBytes(e);
    const auto decode = [&](const std::uint8_t* q, std::size_t index) {
        const std::uint64_t a = file.addr(q);
        std::uint64_t size = full;
        std::uint32_t mask = 0;
        if (e.filtered) {
            size = decodeLe(q, entry - sa - 4);
            mask = std::uint32_t(decodeLe(q + entry - sa - 4, 4));
        }
        table.chunks[index] = locate(file, e, a, size, mask);
    };
    const std::uint64_t pageElems = std::uint64_t(1) << pageBits;
    const std::size_t pages = nelmts > pageElems ? std::size_t((nelmts + pageElems - 1) / pageElems) : 0;
    const std::size_t bitmap = (pages + 7) / 8;
    const std::size_t prefix = 6 + sa + bitmap + 4; // signature, version, client, header address, bitmap, checksum
    const std::size_t blockSize = pages ? prefix : prefix + std::size_t(nelmts) * entry;
    const std::vector<std::uint8_t> block = file.read(dblk, blockSize, "fixed array data block");
    if (std::memcmp(block.data(), "FADB", 4) != 0) notUsable("no fixed array data block signature");
    checkChecksum(block, "fixed array data block");
    if (block[4] != 0 || block[5] != client) notUsable("fixed array data block of another version or client");
    const std::uint8_t* q = block.data() + 6;
    if (file.addr(q) != addr) notUsable("fixed array data block of another header");
    table.pages = pages;
    if (!pages) {
        for (std::size_t i = 0; i < nelmts; ++i) decode(q + i * entry, i);
        return;
    }
    const std::uint8_t* init = q; // the page-init bitmap, most significant bit first
    const std::uint64_t pageBytes = pageElems * entry + 4;
    for (std::size_t page = 0; page < pages; ++page) {
        if (!(init[page / 8] & (0x80u >> (page % 8)))) continue; // never initialized: every chunk unwritten
        const std::size_t first = std::size_t(page * pageElems);
        const std::size_t count = std::size_t(std::min<std::uint64_t>(pageElems, nelmts - first));
        const std::vector<std::uint8_t> bytes =
            file.read(dblk + prefix + page * pageBytes, count * entry + 4, "fixed array data block page");
        checkChecksum(bytes, "fixed array data block page");
        for (std::size_t i = 0; i < count; ++i) decode(bytes.data() + i * entry, first + i);
    }
}

/// fixedExtent: the dataset's maximum dims are its dims (else a fixed array would number its
/// chunks over the maximum grid, which this does not read).
ChunkTable parse(const FileView& file, const ChunkIndexExpect& e, std::uint64_t headerAddr, bool fixedExtent)
{
    const std::vector<std::uint8_t> m = layoutMessage(file, headerAddr);
    const std::size_t rank = e.dims.size();
    if (m.size() < 2) notUsable("short data layout message");
    if (m[0] != 4) notUsable("data layout message version " + std::to_string(m[0]) + " (a B-tree chunk index)");
    if (m[1] != 2) notUsable("not a chunked layout");
    if (m.size() < 5) notUsable("short data layout message");
    const unsigned flags = m[2];
    if (flags & ~0x02u) notUsable("partial edge chunks left unfiltered, or unknown layout flags");
    const std::size_t ndims = m[3], width = m[4];
    if (ndims != rank + 1 || width == 0 || width > 8) notUsable("chunk dimensions unlike the dataset's");
    std::size_t pos = 5;
    if (m.size() < pos + ndims * width + 1) notUsable("short data layout message");
    for (std::size_t d = 0; d < ndims; ++d) {
        const std::uint64_t v = decodeLe(&m[pos + d * width], width);
        if (v != (d < rank ? e.chunk[d] : e.elementSize)) notUsable("chunk dimensions unlike the dataset's");
    }
    pos += ndims * width;
    const unsigned type = m[pos++];

    if ((type == 1 || type == 3) && !fixedExtent) notUsable("maximum dims beyond the current ones");
    ChunkTable table;
    table.chunks.assign(std::size_t(chunkCount(e)), ChunkLocation{});
    const auto need = [&](std::size_t n) {
        if (m.size() < pos + n) notUsable("short data layout message");
    };
    switch (type) {
    case 1: { // single chunk: the layout message holds it
        table.indexType = "single chunk";
        if (table.chunks.size() != 1) notUsable("a single-chunk index for several chunks");
        if (bool(flags & 0x02) != e.filtered) notUsable("single chunk filtered unlike the dataset");
        std::uint64_t size = chunkBytes(e);
        std::uint32_t mask = 0;
        need((e.filtered ? file.sizeofSize() + 4 : 0) + file.sizeofAddr());
        const std::uint8_t* p = &m[pos];
        if (e.filtered) {
            size = file.length(p);
            mask = std::uint32_t(decodeLe(p, 4));
            p += 4;
        }
        table.chunks[0] = locate(file, e, file.addr(p), size, mask);
        return table;
    }
    case 3: { // fixed array
        table.indexType = "fixed array";
        need(1 + file.sizeofAddr());
        table.pageBits = m[pos];
        if (table.pageBits == 0 || table.pageBits > 30) notUsable("fixed array page bits out of range");
        const std::uint8_t* p = &m[pos + 1];
        const std::uint64_t addr = file.addr(p);
        if (addr == kUndefined) return table; // index not created: nothing written
        readFixedArray(file, e, addr, table.pageBits, table);
        return table;
    }
    case 2:
        notUsable("implicit chunk index");
    case 4:
        notUsable("extensible array chunk index (an unlimited dimension)");
    case 5:
        notUsable("version 2 B-tree chunk index (unlimited dimensions)");
    default:
        notUsable("chunk index type " + std::to_string(type));
    }
}

} // namespace

std::optional<ChunkTable> readChunkTable(hid_t dset, int fd, const ChunkIndexExpect& expect, std::string* whyNot)
{
    try {
        if (expect.dims.empty() || expect.chunk.size() != expect.dims.size() || expect.elementSize == 0)
            notUsable("no chunk shape");
        for (hsize_t c : expect.chunk)
            if (c == 0) notUsable("a chunk dimension of 0");
        std::uint64_t headerAddr = 0;
        bool fixedExtent = false;
        hsize_t userblock = 0;
        std::size_t sizeofAddr = 0, sizeofSize = 0;
        {
            Lock lock;
            bool ok = false;
            H5O_info_t info{};
            const hid_t space = H5Dget_space(dset);
            if (space >= 0) {
                const int rank = H5Sget_simple_extent_ndims(space);
                if (rank == int(expect.dims.size())) {
                    std::vector<hsize_t> dims(static_cast<std::size_t>(rank)), maxDims(static_cast<std::size_t>(rank));
                    ok = H5Sget_simple_extent_dims(space, dims.data(), maxDims.data()) >= 0 && dims == expect.dims;
                    fixedExtent = maxDims == dims;
                }
                H5Sclose(space);
            }
            const hid_t file = ok ? H5Iget_file_id(dset) : H5I_INVALID_HID;
            const hid_t fcpl = file >= 0 ? H5Fget_create_plist(file) : H5I_INVALID_HID;
            ok = fcpl >= 0 && H5Pget_sizes(fcpl, &sizeofAddr, &sizeofSize) >= 0 && H5Pget_userblock(fcpl, &userblock) >= 0 &&
                 H5Oget_info2(dset, &info, H5O_INFO_BASIC) >= 0;
            // Closing ids we own fails only for ids that are not ours.
            if (fcpl >= 0) H5Pclose(fcpl);
            if (file >= 0) H5Fclose(file);
            H5Eclear2(H5E_DEFAULT);
            if (!ok) notUsable("HDF5 does not give the dataset's extent, address or the file's sizes");
            headerAddr = info.addr;
        }
        const auto width = [](std::size_t w) { return w == 2 || w == 4 || w == 8; };
        if (!width(sizeofAddr) || !width(sizeofSize)) notUsable("offsets or lengths of an unusual width");
        const FileView file(fd, userblock, sizeofAddr, sizeofSize);
        return parse(file, expect, headerAddr, fixedExtent);
    } catch (const NotUsable& e) {
        if (whyNot) *whyNot = e.why;
        return std::nullopt;
    } catch (const std::bad_alloc&) {
        if (whyNot) *whyNot = "out of memory";
        return std::nullopt;
    }
}

} // namespace vx::storage::h5
