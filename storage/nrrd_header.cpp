// NRRD headers (http://teem.sourceforge.net/nrrd/format.html): the fields that say how voxels
// are stored and placed, parsed and checked before any data file is opened
// (parseNrrdHeader, storage/volume_detail.hpp). The data itself is read by volume_nrrd.cpp.
#include <algorithm>
#include <bit>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <istream>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "pipeline/error.hpp"
#include "storage/dtype.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::detail {

namespace fs = std::filesystem;

namespace {

constexpr std::size_t kMaxHeaderLine = 1u << 20; ///< longer lines mean a missing blank line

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
            diagonal[a] = (*d)[a]; // negative: a flipped axis (the reader mirrors it)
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
        h.dataName = p;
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
    if (h.directions) probe = unflipped(probe);
    checkedVoxelCount(probe.dims, probe.dtype, h.what);
    checkedVoxelCount(probe.dims, DType::F64, h.what); // float buffers sized from dims must fit too
    checkGeometry(probe, h.what);
    return h;
}

VolumeInfo unflipped(const VolumeInfo& info)
{
    VolumeInfo out = info;
    for (std::size_t a = 0; a < 3; ++a) {
        if (!(info.spacing[a] < 0)) continue;
        // Voxel i sits at o + i d (d < 0); read mirrored, voxel i is file voxel n - 1 - i, at
        // o + (n - 1) d + i |d|.
        out.origin[a] = info.origin[a] + double(info.dims[a] - 1) * info.spacing[a];
        out.spacing[a] = -info.spacing[a];
    }
    return out;
}

} // namespace vx::storage::detail
