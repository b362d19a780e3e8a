// NumPy .npy back-end (format versions 1.0, 2.0 and 3.0): a 3-D C-order array of shape
// (z, y, x), as NumPy and h5py users write volumes, read through a read-only memory map.
//
// The file is mapped, never loaded: read() converts the requested rows straight out of the
// map (byte-swapped first for '>' dtypes), so it is thread-safe without a lock and pages in
// only what is asked for. Should the file shrink while mapped, touching the lost pages raises
// SIGBUS; inputs are not expected to change under a running render.
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "pipeline/error.hpp"
#include "pipeline/trace.hpp"
#include "storage/dtype.hpp"
#include "storage/posix_file.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::detail {

namespace fs = std::filesystem;

namespace {

constexpr std::size_t kMaxHeaderBytes = 16u << 20; ///< a longer header dict is not a volume
constexpr std::size_t kSwapBlockElems = 1u << 20;  ///< values byte-swapped per staging copy

using posix::errnoText;

// ---- mmap: thin checked wrapper with a nothrow twin (STYLE.md habit 5) ----

/// A read-only, shared mapping of a whole regular file. Move-only.
class MappedFile {
public:
    /// @throw vx::InputError when the file is missing or not a regular file, vx::Error when
    ///        mmap fails. tooSmall: files shorter than this are rejected before mapping.
    MappedFile(const fs::path& path, std::size_t tooSmall)
    {
        const std::string what = path.string();
        const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
        if (fd < 0) {
            if (errno == ENOENT) {
                throw InputError(what + ": no such file");
            }
            throw InputError(what + ": cannot open (" + errnoText() + ")");
        }
        struct stat st {};
        std::string failure;
        bool input = true;
        if (::fstat(fd, &st) != 0) {
            failure = ": stat failed: " + errnoText();
            input = false;
        } else if (S_ISDIR(st.st_mode)) {
            failure = ": is a folder, not a volume";
        } else if (!S_ISREG(st.st_mode)) {
            failure = ": not a regular file";
        } else if (static_cast<std::size_t>(st.st_size) < tooSmall) {
            failure = ": not a NumPy .npy file (" + std::to_string(st.st_size) + " bytes)";
        } else {
            m_size = static_cast<std::size_t>(st.st_size);
            void* p = ::mmap(nullptr, m_size, PROT_READ, MAP_SHARED, fd, 0);
            if (p == MAP_FAILED) {
                failure = ": mmap of " + std::to_string(m_size) + " bytes failed: " + errnoText();
                input = false;
                m_size = 0;
            } else {
                m_data = static_cast<const std::byte*>(p);
            }
        }
        ::close(fd); // read-only descriptor, and the mapping outlives it: a failed close loses nothing
        if (!failure.empty()) {
            if (input) {
                throw InputError(what + failure);
            }
            throw Error(what + failure);
        }
    }
    MappedFile(const MappedFile&) = delete;
    MappedFile& operator=(const MappedFile&) = delete;
    MappedFile(MappedFile&& other) noexcept
        : m_data(std::exchange(other.m_data, nullptr)), m_size(std::exchange(other.m_size, 0))
    {
    }
    MappedFile& operator=(MappedFile&& other) noexcept
    {
        if (this != &other) {
            unmapNothrow();
            m_data = std::exchange(other.m_data, nullptr);
            m_size = std::exchange(other.m_size, 0);
        }
        return *this;
    }
    ~MappedFile() { unmapNothrow(); }

    std::span<const std::byte> bytes() const noexcept { return {m_data, m_size}; }

    void unmapNothrow() noexcept
    {
        if (m_data != nullptr) {
            // Fails only for a range that is not a mapping of ours; nothing to do about it here.
            ::munmap(const_cast<std::byte*>(std::exchange(m_data, nullptr)), m_size);
            m_size = 0;
        }
    }

private:
    const std::byte* m_data = nullptr;
    std::size_t m_size = 0;
};

// ---- the header: a Python dict literal ----

/// The few Python literals a .npy header holds.
struct PyValue {
    enum class Kind : std::uint8_t { Str, Int, Bool, None, Seq, Dict } kind = Kind::None;
    std::string str;
    std::int64_t num = 0;
    bool flag = false;
    std::vector<PyValue> items;                          ///< Seq: tuple or list
    // Dict: string keys in order, and their values. Two vectors, not one of pairs: a pair needs
    // PyValue complete where this member is declared (clang with libstdc++ refuses it).
    std::vector<std::string> keys;
    std::vector<PyValue> values;
};

class PyParser {
public:
    PyParser(std::string_view text, std::string what) : m_text(text), m_what(std::move(what)) {}

    PyValue parseAll()
    {
        PyValue v = value(0);
        skipSpace();
        if (m_pos != m_text.size()) {
            throw fail("unexpected text after the dict");
        }
        return v;
    }

private:
    InputError fail(const std::string& why) const
    {
        return InputError(m_what + ": malformed .npy header (" + why + " at character " + std::to_string(m_pos) + ")");
    }

    void skipSpace()
    {
        while (m_pos < m_text.size() && std::isspace(static_cast<unsigned char>(m_text[m_pos]))) {
            ++m_pos;
        }
    }

    bool take(char c)
    {
        skipSpace();
        if (m_pos < m_text.size() && m_text[m_pos] == c) {
            ++m_pos;
            return true;
        }
        return false;
    }

    PyValue value(int depth)
    {
        if (depth > 16) {
            throw fail("nested too deeply");
        }
        skipSpace();
        if (m_pos >= m_text.size()) {
            throw fail("text ends early");
        }
        const char c = m_text[m_pos];
        PyValue v;
        if (c == '{') {
            ++m_pos;
            v.kind = PyValue::Kind::Dict;
            while (!take('}')) {
                PyValue key = value(depth + 1);
                if (key.kind != PyValue::Kind::Str) {
                    throw fail("dict key is not a string");
                }
                if (!take(':')) {
                    throw fail("expected ':'");
                }
                v.keys.push_back(std::move(key.str));
                v.values.push_back(value(depth + 1));
                if (!take(',')) {
                    if (!take('}')) {
                        throw fail("expected ',' or '}'");
                    }
                    break;
                }
            }
            return v;
        }
        if (c == '(' || c == '[') {
            const char close = c == '(' ? ')' : ']';
            ++m_pos;
            v.kind = PyValue::Kind::Seq;
            while (!take(close)) {
                v.items.push_back(value(depth + 1));
                if (!take(',')) {
                    if (!take(close)) {
                        throw fail(std::string("expected ',' or '") + close + "'");
                    }
                    break;
                }
            }
            return v;
        }
        if (c == '\'' || c == '"') {
            ++m_pos;
            v.kind = PyValue::Kind::Str;
            while (m_pos < m_text.size() && m_text[m_pos] != c) {
                if (m_text[m_pos] == '\\' && m_pos + 1 < m_text.size()) {
                    ++m_pos;
                }
                v.str.push_back(m_text[m_pos++]);
            }
            if (m_pos >= m_text.size()) {
                throw fail("unterminated string");
            }
            ++m_pos;
            return v;
        }
        if (c == '-' || std::isdigit(static_cast<unsigned char>(c))) {
            const bool negative = c == '-';
            m_pos += negative ? 1 : 0;
            const std::size_t start = m_pos;
            std::int64_t n = 0;
            while (m_pos < m_text.size() && std::isdigit(static_cast<unsigned char>(m_text[m_pos]))) {
                if (__builtin_mul_overflow(n, 10, &n) || __builtin_add_overflow(n, m_text[m_pos] - '0', &n)) {
                    throw fail("integer too large");
                }
                ++m_pos;
            }
            if (m_pos == start) {
                throw fail("expected a digit");
            }
            if (m_pos < m_text.size() && (m_text[m_pos] == 'L' || m_text[m_pos] == 'l')) {
                ++m_pos; // Python 2 long literal, from old NumPy versions
            }
            v.kind = PyValue::Kind::Int;
            v.num = negative ? -n : n;
            return v;
        }
        const std::size_t start = m_pos;
        while (m_pos < m_text.size() && (std::isalnum(static_cast<unsigned char>(m_text[m_pos])) || m_text[m_pos] == '_')) {
            ++m_pos;
        }
        const std::string_view word = m_text.substr(start, m_pos - start);
        if (word == "True" || word == "False") {
            v.kind = PyValue::Kind::Bool;
            v.flag = word == "True";
            return v;
        }
        if (word == "None") {
            return v;
        }
        throw fail(word.empty() ? std::string("unexpected character '") + c + "'" : "unknown name '" + std::string(word) + "'");
    }

    std::string_view m_text;
    std::string m_what;
    std::size_t m_pos = 0;
};

const PyValue* field(const PyValue& dict, std::string_view key)
{
    for (std::size_t i = 0; i < dict.keys.size(); ++i) {
        if (dict.keys[i] == key) {
            return &dict.values[i];
        }
    }
    return nullptr;
}

/// '<f4' -> F32 (swap false); '>u2' -> U16 (swap true). @throw vx::InputError naming what.
DType parseDescr(const std::string& descr, bool& swap, const std::string& what)
{
    const auto unsupported = [&] {
        return InputError(what + ": dtype '" + descr + "' is not supported (need u1, i1, u2, i2, u4, i4, f4 or f8)");
    };
    if (descr.size() < 3 || std::string_view("<>|=").find(descr[0]) == std::string_view::npos) {
        throw unsupported();
    }
    struct Code {
        std::string_view code;
        DType type;
    };
    static constexpr Code kCodes[] = {
        {"u1", DType::U8},  {"i1", DType::I8},  {"u2", DType::U16}, {"i2", DType::I16},
        {"u4", DType::U32}, {"i4", DType::I32}, {"f4", DType::F32}, {"f8", DType::F64},
    };
    const std::string_view code = std::string_view(descr).substr(1);
    for (const Code& c : kCodes) {
        if (code == c.code) {
            // '|' (not applicable) and '=' (native) read as stored; '>' is big-endian.
            swap = descr[0] == '>' && dtypeSize(c.type) > 1;
            return c.type;
        }
    }
    throw unsupported();
}

std::string shapeText(const std::vector<PyValue>& items)
{
    std::string s = "(";
    for (std::size_t i = 0; i < items.size(); ++i) {
        if (i > 0) {
            s += ", ";
        }
        s += std::to_string(items[i].num);
    }
    return s + (items.size() == 1 ? ",)" : ")");
}

// ---------------------------------------------------------------------------------------------

class NpyVolumeSource final : public VolumeSource {
public:
    NpyVolumeSource(const fs::path& path, const std::string& name);

    const VolumeInfo& info() const noexcept override { return m_info; }
    void read(const Index3& lo, const Index3& count, std::span<float> dst) const override;

private:
    VolumeInfo m_info;
    MappedFile m_map;
    std::size_t m_dataOffset = 0;
    bool m_swap = false;
};

constexpr std::size_t kPreambleV1 = 10; ///< magic (6) + version (2) + header length (2)

NpyVolumeSource::NpyVolumeSource(const fs::path& path, const std::string& name) : m_map(path, kPreambleV1)
{
    const std::string what = path.string();
    m_info.name = name;
    const std::span<const std::byte> file = m_map.bytes();
    const auto byteAt = [&](std::size_t i) { return static_cast<unsigned char>(file[i]); };
    static constexpr unsigned char kMagic[6] = {0x93, 'N', 'U', 'M', 'P', 'Y'};
    if (std::memcmp(file.data(), kMagic, sizeof kMagic) != 0) {
        throw InputError(what + ": not a NumPy .npy file (no \\x93NUMPY magic)");
    }
    const unsigned major = byteAt(6);
    std::size_t headerLength = 0;
    std::size_t headerStart = 0;
    if (major == 1) {
        headerLength = byteAt(8) | static_cast<std::size_t>(byteAt(9)) << 8;
        headerStart = 10;
    } else if (major == 2 || major == 3) {
        if (file.size() < 12) {
            throw InputError(what + ": truncated .npy header");
        }
        headerLength = byteAt(8) | static_cast<std::size_t>(byteAt(9)) << 8 | static_cast<std::size_t>(byteAt(10)) << 16 |
                       static_cast<std::size_t>(byteAt(11)) << 24;
        headerStart = 12;
    } else {
        throw InputError(what + ": .npy format version " + std::to_string(major) + "." + std::to_string(byteAt(7)) +
                         " is not supported (need 1.0, 2.0 or 3.0)");
    }
    if (headerLength > kMaxHeaderBytes) {
        throw InputError(what + ": .npy header of " + std::to_string(headerLength) + " bytes is not plausible");
    }
    if (file.size() - headerStart < headerLength) {
        throw InputError(what + ": truncated .npy header");
    }
    const std::string_view header(reinterpret_cast<const char*>(file.data() + headerStart), headerLength);
    const PyValue dict = PyParser(header, what).parseAll();
    if (dict.kind != PyValue::Kind::Dict) {
        throw InputError(what + ": malformed .npy header (not a dict)");
    }
    const PyValue* descr = field(dict, "descr");
    const PyValue* fortran = field(dict, "fortran_order");
    const PyValue* shape = field(dict, "shape");
    if (!descr || !fortran || !shape) {
        throw InputError(what + ": malformed .npy header (need 'descr', 'fortran_order' and 'shape')");
    }
    if (descr->kind != PyValue::Kind::Str) {
        throw InputError(what + ": structured dtypes are not supported (need one scalar dtype)");
    }
    m_info.dtype = parseDescr(descr->str, m_swap, what);
    if (fortran->kind != PyValue::Kind::Bool) {
        throw InputError(what + ": malformed .npy header ('fortran_order' is not True or False)");
    }
    if (fortran->flag) {
        throw InputError(what + ": Fortran-order arrays are not supported; use np.ascontiguousarray");
    }
    if (shape->kind != PyValue::Kind::Seq) {
        throw InputError(what + ": malformed .npy header ('shape' is not a tuple)");
    }
    for (const PyValue& s : shape->items) {
        if (s.kind != PyValue::Kind::Int) {
            throw InputError(what + ": malformed .npy header ('shape' holds a non-integer)");
        }
    }
    if (shape->items.size() != 3) {
        throw InputError(what + ": array is " + std::to_string(shape->items.size()) + "-D, shape " +
                         shapeText(shape->items) + "; need a 3-D array (z, y, x)");
    }
    // C order (z, y, x): the last axis varies fastest, which is our x.
    m_info.dims = {shape->items[2].num, shape->items[1].num, shape->items[0].num};
    const std::int64_t count = checkedVoxelCount(m_info.dims, m_info.dtype, what);
    checkedVoxelCount(m_info.dims, DType::F64, what); // float buffers sized from dims must fit too

    m_dataOffset = headerStart + headerLength;
    const std::uint64_t payload = static_cast<std::uint64_t>(count) * dtypeSize(m_info.dtype);
    if (file.size() - m_dataOffset < payload) {
        throw InputError(what + ": truncated: " + std::to_string(file.size() - m_dataOffset) +
                         " bytes of data, expected " + std::to_string(payload) + " for shape " +
                         shapeText(shape->items) + " " + descr->str);
    }
}

void NpyVolumeSource::read(const Index3& lo, const Index3& count, std::span<float> dst) const
{
    pipeline::trace::ScopedSpan span("read", -1, dst.size() * dtypeSize(m_info.dtype));
    if (!detail::checkReadBox(m_info, lo, count, dst)) {
        return;
    }
    const Index3& d = m_info.dims;
    const std::size_t esize = dtypeSize(m_info.dtype);
    const std::span<const std::byte> data = m_map.bytes().subspan(m_dataOffset);
    // Whole slices make one contiguous run; otherwise convert row by row.
    const bool contiguous = lo[0] == 0 && count[0] == d[0] && (count[2] == 1 || (lo[1] == 0 && count[1] == d[1]));
    const std::int64_t runs = contiguous ? 1 : count[1] * count[2];
    const std::size_t runElems = contiguous ? dst.size() : static_cast<std::size_t>(count[0]);
    std::vector<std::byte> staging;
    for (std::int64_t r = 0; r < runs; ++r) {
        const std::int64_t y = lo[1] + r % count[1];
        const std::int64_t z = lo[2] + r / count[1];
        const std::size_t first = static_cast<std::size_t>(((z * d[1] + y) * d[0] + lo[0])) * esize;
        const std::span<float> out = dst.subspan(static_cast<std::size_t>(r) * runElems, runElems);
        if (!m_swap) {
            convertToFloat(m_info.dtype, data.subspan(first, runElems * esize), out);
            continue;
        }
        // Big-endian: swap a bounded copy, so a whole-slab read does not double its memory.
        for (std::size_t i = 0; i < runElems; i += kSwapBlockElems) {
            const std::size_t n = std::min(kSwapBlockElems, runElems - i);
            const std::span<const std::byte> src = data.subspan(first + i * esize, n * esize);
            staging.assign(src.begin(), src.end());
            byteSwapInPlace(staging, esize);
            convertToFloat(m_info.dtype, staging, out.subspan(i, n));
        }
    }
}

} // namespace

std::unique_ptr<VolumeSource> openNpyVolume(const std::string& path, const std::string& name)
{
    return std::make_unique<NpyVolumeSource>(fs::path(path), name);
}

} // namespace vx::storage::detail
