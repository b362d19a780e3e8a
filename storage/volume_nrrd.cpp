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
//    Measured, 256^3 f32 in 64^3 bricks, 2 cores: raw 0.06 s, gzip 6 s (full scan: 0.5 s).
//    For out-of-core rendering of a gzip NRRD, convert it once (an HDF5 or brick-store writer
//    reads it in z order) or let the renderer hold it in memory.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <bit>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <utility>
#include <vector>

#include "pipeline/error.hpp"
#include "pipeline/trace.hpp"
#include "storage/dtype.hpp"
#include "storage/posix_file.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::detail {

namespace fs = std::filesystem;

void byteSwapInPlace(std::span<std::byte> data, std::size_t elemSize) noexcept
{
    if (elemSize < 2) {
        return;
    }
    for (std::size_t i = 0; i + elemSize <= data.size(); i += elemSize) {
        std::reverse(data.begin() + static_cast<std::ptrdiff_t>(i),
                     data.begin() + static_cast<std::ptrdiff_t>(i + elemSize));
    }
}

namespace {

constexpr std::size_t kReadBlockBytes = 8u << 20;   ///< largest single fetch into a staging buffer
constexpr std::size_t kMaxHeaderLine = 1u << 20;    ///< longer lines mean a missing blank line
constexpr std::size_t kGzipInputBytes = 64u << 10; ///< compressed bytes per pread
constexpr std::size_t kGzipSkipBytes = 64u << 10;  ///< scratch for inflating bytes nobody wants
/// Decoders per gzip volume, created as needed (about 170 KiB each). Idle decoders act as
/// checkpoints: any read pattern made of up to this many increasing sequences is linear,
/// e.g. bricks read layer by layer with up to this many bricks per z-layer.
constexpr std::size_t kMaxGzipDecoders = 32;

using posix::errnoText;
using posix::Fd;
using posix::preadAll;
using posix::preadSome;

/// Opens a regular file for reading. @throw vx::InputError naming it.
Fd openRegular(const fs::path& path, std::int64_t& size)
{
    Fd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
    if (fd.get() < 0) {
        if (errno == ENOENT) {
            throw InputError(path.string() + ": no such file");
        }
        throw InputError(path.string() + ": cannot open (" + errnoText() + ")");
    }
    struct stat st {};
    if (::fstat(fd.get(), &st) != 0) {
        throw Error(path.string() + ": stat failed: " + errnoText());
    }
    if (!S_ISREG(st.st_mode)) {
        throw InputError(path.string() + (S_ISDIR(st.st_mode) ? ": is a folder, not a volume" : ": not a regular file"));
    }
    size = static_cast<std::int64_t>(st.st_size);
    return fd;
}

// ---- header ----

using Encoding = NrrdEncoding;

std::string lower(std::string_view s)
{
    std::string out(s);
    for (char& c : out) {
        c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    }
    return out;
}

std::string_view trim(std::string_view s)
{
    while (!s.empty() && std::isspace(static_cast<unsigned char>(s.front()))) {
        s.remove_prefix(1);
    }
    while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) {
        s.remove_suffix(1);
    }
    return s;
}

std::vector<std::string_view> words(std::string_view s)
{
    std::vector<std::string_view> out;
    std::size_t i = 0;
    while (i < s.size()) {
        while (i < s.size() && std::isspace(static_cast<unsigned char>(s[i]))) {
            ++i;
        }
        const std::size_t start = i;
        while (i < s.size() && !std::isspace(static_cast<unsigned char>(s[i]))) {
            ++i;
        }
        if (i > start) {
            out.push_back(s.substr(start, i - start));
        }
    }
    return out;
}

/// "unsigned   Short" -> "unsigned short".
std::string normalizedWords(std::string_view s)
{
    std::string out;
    for (std::string_view w : words(s)) {
        if (!out.empty()) {
            out += ' '; // piecewise: GCC 12 warns falsely (-Wrestrict) on "x" + std::string&&
        }
        out += lower(w);
    }
    return out;
}

std::optional<double> parseDouble(std::string_view s)
{
    s = trim(s);
    if (!s.empty() && s.front() == '+') {
        s.remove_prefix(1);
    }
    double v = 0;
    const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
    if (s.empty() || ec != std::errc() || end != s.data() + s.size()) {
        return std::nullopt;
    }
    return v;
}

std::optional<std::int64_t> parseInt(std::string_view s)
{
    s = trim(s);
    if (!s.empty() && s.front() == '+') {
        s.remove_prefix(1);
    }
    std::int64_t v = 0;
    const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
    if (s.empty() || ec != std::errc() || end != s.data() + s.size()) {
        return std::nullopt;
    }
    return v;
}

DType parseNrrdType(std::string_view value, const std::string& what)
{
    struct Name {
        std::string_view text;
        DType type;
    };
    static constexpr Name kNames[] = {
        {"signed char", DType::I8},         {"int8", DType::I8},
        {"int8_t", DType::I8},              {"uchar", DType::U8},
        {"unsigned char", DType::U8},       {"uint8", DType::U8},
        {"uint8_t", DType::U8},             {"short", DType::I16},
        {"short int", DType::I16},          {"signed short", DType::I16},
        {"signed short int", DType::I16},   {"int16", DType::I16},
        {"int16_t", DType::I16},            {"ushort", DType::U16},
        {"unsigned short", DType::U16},     {"unsigned short int", DType::U16},
        {"uint16", DType::U16},             {"uint16_t", DType::U16},
        {"int", DType::I32},                {"signed int", DType::I32},
        {"int32", DType::I32},              {"int32_t", DType::I32},
        {"uint", DType::U32},               {"unsigned int", DType::U32},
        {"uint32", DType::U32},             {"uint32_t", DType::U32},
        {"float", DType::F32},              {"double", DType::F64},
    };
    const std::string t = normalizedWords(value);
    for (const Name& n : kNames) {
        if (t == n.text) {
            return n.type;
        }
    }
    if (t.find("long") != std::string::npos || t.find("64") != std::string::npos) {
        throw InputError(what + ": type '" + printableText(value) + "' (64-bit integers) is not supported");
    }
    throw InputError(what + ": type '" + printableText(value) +
                     "' is not supported (need an 8-, 16- or 32-bit integer, float or double)");
}

Encoding parseEncoding(std::string_view value, const std::string& what)
{
    const std::string e = lower(trim(value));
    if (e == "raw") {
        return Encoding::Raw;
    }
    if (e == "gzip" || e == "gz") {
        return Encoding::Gzip;
    }
    throw InputError(what + ": unsupported encoding '" + printableText(value) + "' (need raw or gzip)");
}

/// "(1,0,0)" -> {1, 0, 0}; nullopt when not a 3-vector.
std::optional<Vec3d> parseVector(std::string_view s)
{
    s = trim(s);
    if (s.size() < 2 || s.front() != '(' || s.back() != ')') {
        return std::nullopt;
    }
    s = s.substr(1, s.size() - 2);
    Vec3d v{};
    for (int a = 0; a < 3; ++a) {
        const std::size_t comma = s.find(',');
        if ((a < 2) != (comma != std::string_view::npos)) {
            return std::nullopt;
        }
        const std::optional<double> x = parseDouble(s.substr(0, comma));
        if (!x) {
            return std::nullopt;
        }
        v[static_cast<std::size_t>(a)] = *x;
        s = comma == std::string_view::npos ? std::string_view() : s.substr(comma + 1);
    }
    return v;
}

/// "(a,b,c) (d,e,f) (g,h,i)": vectors may hold spaces, so split at ")" rather than at blanks.
std::vector<std::string_view> vectorTexts(std::string_view s)
{
    std::vector<std::string_view> out;
    s = trim(s);
    while (!s.empty()) {
        std::size_t end = s.front() == '(' ? s.find(')') : s.find_first_of(" \t");
        end = end == std::string_view::npos ? s.size() : end + (s.front() == '(' ? 1 : 0);
        out.push_back(s.substr(0, end));
        s = trim(s.substr(end));
    }
    return out;
}

/// A header line fit for a one-line message: at most 60 characters, control bytes as '?'
/// (a header missing its blank line runs into binary data).
std::string printable(std::string_view line)
{
    std::string out(line.substr(0, 60));
    for (char& c : out) {
        if (!std::isprint(static_cast<unsigned char>(c))) {
            c = '?';
        }
    }
    return line.size() > 60 ? out + "..." : out;
}

/// Reads one line (without "\n" or "\r\n"); false at end of file with nothing read.
bool readLine(std::istream& in, std::string& line, const std::string& what)
{
    line.clear();
    char c = 0;
    bool any = false;
    while (in.get(c)) {
        any = true;
        if (c == '\n') {
            break;
        }
        line.push_back(c);
        if (line.size() > kMaxHeaderLine) {
            throw InputError(what + ": header line longer than 1 MiB (missing blank line before the data?)");
        }
    }
    if (!line.empty() && line.back() == '\r') {
        line.pop_back();
    }
    return any;
}

void applyField(NrrdHeader& h, const std::string& field, std::string_view value, const fs::path& headerPath)
{
    const std::string& what = h.what;
    const auto bad = [&](const std::string& why) {
        return InputError(what + ": field '" + field + ": " + printable(value) + "': " + why);
    };
    if (field == "type") {
        h.dtype = parseNrrdType(value, what);
    } else if (field == "dimension") {
        const std::optional<std::int64_t> d = parseInt(value);
        if (!d) {
            throw bad("not an integer");
        }
        if (*d != 3) {
            throw InputError(what + ": dimension " + std::to_string(*d) + " is not supported (need a 3-D volume)");
        }
        h.dimension = 3;
    } else if (field == "sizes") {
        const std::vector<std::string_view> w = words(value);
        if (w.size() != 3) {
            throw bad("need three sizes (x y z) for a 3-D volume");
        }
        Index3 s{};
        for (int a = 0; a < 3; ++a) {
            const std::optional<std::int64_t> v = parseInt(w[static_cast<std::size_t>(a)]);
            if (!v) {
                throw bad("'" + std::string(w[static_cast<std::size_t>(a)]) + "' is not an integer");
            }
            s[static_cast<std::size_t>(a)] = *v;
        }
        h.sizes = s;
    } else if (field == "endian") {
        const std::string e = lower(trim(value));
        if (e == "little") {
            h.endian = std::endian::little;
        } else if (e == "big") {
            h.endian = std::endian::big;
        } else {
            throw bad("need little or big");
        }
    } else if (field == "encoding") {
        h.encoding = parseEncoding(value, what);
    } else if (field == "spacings") {
        const std::vector<std::string_view> w = words(value);
        if (w.size() != 3) {
            throw bad("need three spacings");
        }
        Vec3d s{};
        for (int a = 0; a < 3; ++a) {
            const std::optional<double> v = parseDouble(w[static_cast<std::size_t>(a)]);
            if (!v) {
                throw bad("'" + std::string(w[static_cast<std::size_t>(a)]) + "' is not a number");
            }
            s[static_cast<std::size_t>(a)] = std::isnan(*v) ? 1.0 : *v; // NaN: spacing unknown
        }
        h.spacings = s;
    } else if (field == "space directions") {
        const std::vector<std::string_view> v = vectorTexts(value);
        if (v.size() != 3) {
            throw bad("need three direction vectors");
        }
        Vec3d diagonal{};
        for (std::size_t a = 0; a < 3; ++a) {
            const std::optional<Vec3d> d = parseVector(v[a]);
            if (!d) {
                throw bad("'" + std::string(v[a]) + "' is not a vector (x,y,z)");
            }
            for (std::size_t b = 0; b < 3; ++b) {
                if (b != a && (*d)[b] != 0.0) {
                    throw InputError(what + ": oblique space directions are not supported (need a diagonal matrix)");
                }
            }
            if ((*d)[a] < 0.0) {
                throw InputError(what + ": space directions with a negative entry (a flipped axis) are not supported");
            }
            diagonal[a] = (*d)[a];
        }
        h.directions = diagonal;
    } else if (field == "space origin") {
        const std::optional<Vec3d> o = parseVector(value);
        if (!o) {
            throw bad("need a vector (x,y,z)");
        }
        h.origin = *o;
    } else if (field == "space dimension") {
        const std::optional<std::int64_t> d = parseInt(value);
        if (d != std::optional<std::int64_t>(3)) {
            throw bad("need a 3-D space");
        }
    } else if (field == "byte skip") {
        const std::optional<std::int64_t> v = parseInt(value);
        if (!v || *v < -1) {
            throw bad("need an integer >= -1");
        }
        h.byteSkip = *v;
    } else if (field == "line skip") {
        const std::optional<std::int64_t> v = parseInt(value);
        if (!v || *v < 0) {
            throw bad("need an integer >= 0");
        }
        h.lineSkip = *v;
    } else if (field == "data file" || field == "datafile") {
        const std::string_view name = trim(value);
        const std::vector<std::string_view> w = words(name);
        if (name.empty()) {
            throw bad("no file name");
        }
        if (w.front() == "LIST" || (name.find('%') != std::string_view::npos && w.size() >= 4)) {
            throw InputError(what + ": several data files ('data file: " + printableText(name) + "') are not supported");
        }
        const fs::path p(name);
        h.dataFile = p.is_absolute() ? p : headerPath.parent_path() / p;
    }
    // Other fields (kinds, centers, labels, units, space, axis mins, content, min/max, ...)
    // do not change how voxels are read or placed here.
}

} // namespace

NrrdHeader parseNrrdHeader(std::istream& in, const fs::path& path, bool detachedName)
{
    NrrdHeader h;
    h.what = path.string();
    char magic[8] = {};
    in.read(magic, sizeof magic);
    if (in.gcount() != 8 || std::memcmp(magic, "NRRD000", 7) != 0 || magic[7] < '1' || magic[7] > '5') {
        throw InputError(h.what + ": not a NRRD file (no 'NRRD0001'..'NRRD0005' magic)");
    }
    std::string line;
    readLine(in, line, h.what); // rest of the magic line
    bool blank = false;
    while (readLine(in, line, h.what)) {
        if (line.empty()) {
            blank = true;
            break;
        }
        if (line.front() == '#') {
            continue;
        }
        const std::size_t colon = line.find(':');
        if (colon == std::string::npos) {
            throw InputError(h.what + ": malformed header line '" + printable(line) + "' (need 'field: value')");
        }
        if (colon + 1 < line.size() && line[colon + 1] == '=') {
            continue; // "key:=value" pairs carry no geometry
        }
        applyField(h, lower(trim(std::string_view(line).substr(0, colon))), trim(std::string_view(line).substr(colon + 1)),
                   path);
    }
    if (blank && !h.dataFile) {
        h.headerEnd = static_cast<std::int64_t>(in.tellg());
    }
    if (!h.dataFile) {
        if (detachedName) {
            throw InputError(h.what + ": detached header has no 'data file' field");
        }
        if (!blank) {
            throw InputError(h.what + ": no blank line ends the header, so no data follows it");
        }
    }
    if (!h.dtype) {
        throw InputError(h.what + ": no 'type' field");
    }
    if (!h.dimension) {
        throw InputError(h.what + ": no 'dimension' field");
    }
    if (!h.sizes) {
        throw InputError(h.what + ": no 'sizes' field");
    }
    if (!h.encoding) {
        throw InputError(h.what + ": no 'encoding' field");
    }
    if (!h.endian) {
        if (dtypeSize(*h.dtype) > 1) {
            throw InputError(h.what + ": no 'endian' field (required for type " + std::string(dtypeName(*h.dtype)) + ")");
        }
        h.endian = std::endian::little;
    }
    if (h.byteSkip == -1 && *h.encoding != Encoding::Raw) {
        throw InputError(h.what + ": 'byte skip: -1' works only with raw encoding");
    }
    // Sizes and geometry are checked here, before anything is sized from them.
    VolumeInfo probe;
    probe.dims = *h.sizes;
    probe.dtype = *h.dtype;
    probe.spacing = h.directions ? *h.directions : h.spacings.value_or(Vec3d{1.0, 1.0, 1.0});
    probe.origin = h.origin;
    checkedVoxelCount(probe.dims, probe.dtype, h.what);
    checkedVoxelCount(probe.dims, DType::F64, h.what); // float buffers sized from dims must fit too
    checkGeometry(probe, h.what);
    return h;
}

namespace {

/// Reads the header of the file at path. @throw vx::InputError naming it.
NrrdHeader readHeader(const fs::path& path, bool detachedName)
{
    std::ifstream in(path, std::ios::binary);
    if (!in) {
        std::error_code ec;
        if (!fs::exists(path, ec)) {
            throw InputError(path.string() + ": no such file");
        }
        throw InputError(path.string() + ": cannot read (" + errnoText() + ")");
    }
    return parseNrrdHeader(in, path, detachedName);
}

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
    GzipCursor(int fd, std::int64_t begin, std::int64_t end, std::int64_t total, std::string what)
        : m_fd(fd), m_begin(begin), m_end(end), m_total(total), m_what(std::move(what)), m_in(kGzipInputBytes)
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
    GzipPool(int fd, std::int64_t begin, std::int64_t end, std::int64_t total, std::string what)
        : m_fd(fd), m_begin(begin), m_end(end), m_total(total), m_what(std::move(what))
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
                m_slots.push_back(Slot{std::make_unique<GzipCursor>(m_fd, m_begin, m_end, m_total, m_what)});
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
    std::condition_variable m_idle;
    std::vector<Slot> m_slots;
    std::uint64_t m_tick = 0;
};

// ---- reading boxes ----

/// Reads box [lo, lo + count) of a dense x-fastest array of info.dtype (byte-swapped when
/// swap) into dst. fetch(byteOffset, span) supplies the stored bytes; it is called with
/// strictly increasing, non-overlapping offsets, so a sequential decoder can serve it.
template <class Fetch>
void readBox(const VolumeInfo& info, bool swap, const Index3& lo, const Index3& count, std::span<float> dst,
             Fetch&& fetch)
{
    const Index3& d = info.dims;
    const std::size_t esize = dtypeSize(info.dtype);
    const bool direct = info.dtype == DType::F32 && !swap;
    std::vector<std::byte> staging;
    const auto toFloat = [&](std::span<std::byte> bytes, float* out) {
        if (swap) {
            byteSwapInPlace(bytes, esize);
        }
        convertToFloat(info.dtype, bytes, std::span<float>(out, bytes.size() / esize));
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
    const auto index = [&](std::int64_t x, std::int64_t y, std::int64_t z) { return (z * d[1] + y) * d[0] + x; };
    const std::int64_t blockElems = std::max<std::int64_t>(1, static_cast<std::int64_t>(kReadBlockBytes / esize));
    float* out = dst.data();

    if (lo[0] == 0 && count[0] == d[0] && (count[2] == 1 || (lo[1] == 0 && count[1] == d[1]))) {
        // One contiguous range (whole slices, or rows of one slice): blocks of kReadBlockBytes.
        const std::int64_t total = count[0] * count[1] * count[2];
        const std::int64_t first = index(0, lo[1], lo[2]);
        for (std::int64_t i = 0; i < total; i += blockElems) {
            const std::size_t n = static_cast<std::size_t>(std::min(blockElems, total - i));
            run(first + i, n, out);
            out += n;
        }
        return;
    }
    // Part rows (a brick): one fetch per z-slice spanning all its rows when that reads at most
    // 8x the bytes needed (a call per short row costs more than the extra copy), else per row.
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

// ---------------------------------------------------------------------------------------------

class NrrdVolumeSource final : public VolumeSource {
public:
    NrrdVolumeSource(const fs::path& headerPath, const std::string& name);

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

NrrdVolumeSource::NrrdVolumeSource(const fs::path& headerPath, const std::string& name)
{
    const std::string ext = lower(headerPath.extension().string());
    const NrrdHeader h = readHeader(headerPath, ext == ".nhdr");
    m_info.name = name;
    m_info.dims = *h.sizes;
    m_info.dtype = *h.dtype;
    m_info.spacing = h.directions ? *h.directions : h.spacings.value_or(Vec3d{1.0, 1.0, 1.0});
    m_info.origin = h.origin;
    m_encoding = *h.encoding;
    if (m_encoding == Encoding::Gzip) {
        m_info.filters.push_back("gzip");
    }
    m_swap = dtypeSize(m_info.dtype) > 1 && *h.endian != std::endian::native;
    const std::int64_t count = checkedVoxelCount(m_info.dims, m_info.dtype, h.what); // checked by parseNrrdHeader
    const std::int64_t payload = count * static_cast<std::int64_t>(dtypeSize(m_info.dtype));

    const fs::path dataPath = h.dataFile ? *h.dataFile : headerPath;
    m_dataName = dataPath.string();
    m_info.files = {headerPath.string(), m_dataName};
    std::int64_t fileSize = 0;
    try {
        m_fd = openRegular(dataPath, fileSize);
    } catch (const InputError& e) {
        if (!h.dataFile) throw;
        throw InputError(std::string(e.what()) + " (the data file " + h.what + " names)");
    }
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
    m_gzip = std::make_unique<GzipPool>(m_fd.get(), start, fileSize, m_skip + payload, m_dataName);
}

void NrrdVolumeSource::read(const Index3& lo, const Index3& count, std::span<float> dst) const
{
    pipeline::trace::ScopedSpan span("read", -1, dst.size() * dtypeSize(m_info.dtype));
    if (!detail::checkReadBox(m_info, lo, count, dst)) {
        return;
    }
    if (m_encoding == Encoding::Raw) {
        readBox(m_info, m_swap, lo, count, dst, [&](std::int64_t offset, std::span<std::byte> bytes) {
            preadAll(m_fd.get(), bytes.data(), bytes.size(), m_dataStart + offset, m_dataName);
        });
        return;
    }
    const Index3& d = m_info.dims;
    const std::int64_t first = ((lo[2] * d[1] + lo[1]) * d[0] + lo[0]) * static_cast<std::int64_t>(dtypeSize(m_info.dtype));
    const GzipPool::Lease cursor = m_gzip->acquire(m_skip + first);
    readBox(m_info, m_swap, lo, count, dst, [&](std::int64_t offset, std::span<std::byte> bytes) {
        cursor->seek(m_skip + offset);
        cursor->read(bytes);
    });
}

} // namespace

std::unique_ptr<VolumeSource> openNrrdVolume(const std::string& path, const std::string& name)
{
    return std::make_unique<NrrdVolumeSource>(fs::path(path), name);
}

} // namespace vx::storage::detail
