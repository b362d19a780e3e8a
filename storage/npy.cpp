// NumPy .npy headers: the preamble, the header dict (a small parser of the Python literals
// NumPy writes there) and the writer (storage/npy.hpp).
#include "storage/npy.hpp"

#include <cctype>
#include <cstring>
#include <utility>

#include "pipeline/error.hpp"
#include "storage/dtype.hpp"
#include "storage/posix_file.hpp"

namespace vx::storage::npy {

namespace {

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

} // namespace

std::size_t headerEnd(std::span<const std::byte> prefix, std::uint64_t fileSize, const std::string& what)
{
    const auto byteAt = [&](std::size_t i) { return static_cast<unsigned char>(prefix[i]); };
    static constexpr unsigned char kMagic[6] = {0x93, 'N', 'U', 'M', 'P', 'Y'};
    if (fileSize < 10 || prefix.size() < 10) {
        throw InputError(what + ": not a NumPy .npy file (" + std::to_string(fileSize) + " bytes)");
    }
    if (std::memcmp(prefix.data(), kMagic, sizeof kMagic) != 0) {
        throw InputError(what + ": not a NumPy .npy file (no \\x93NUMPY magic)");
    }
    const unsigned major = byteAt(6);
    std::size_t headerLength = 0;
    std::size_t headerStart = 0;
    if (major == 1) {
        headerLength = byteAt(8) | static_cast<std::size_t>(byteAt(9)) << 8;
        headerStart = 10;
    } else if (major == 2 || major == 3) { // 3.0 differs from 2.0 only in allowing UTF-8
        if (fileSize < 12 || prefix.size() < 12) {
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
    if (fileSize - headerStart < headerLength) {
        throw InputError(what + ": truncated .npy header");
    }
    return headerStart + headerLength;
}

Header parseHeader(std::span<const std::byte> bytes, std::uint64_t fileSize, const std::string& what)
{
    const std::size_t end = headerEnd(bytes.first(std::min(bytes.size(), kPreambleBytes)), fileSize, what);
    if (bytes.size() < end) {
        throw InputError(what + ": truncated .npy header");
    }
    const std::size_t start = bytes[6] == std::byte{1} ? 10 : 12;
    const std::string_view text(reinterpret_cast<const char*>(bytes.data() + start), end - start);
    const PyValue dict = PyParser(text, what).parseAll();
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
    if (fortran->kind != PyValue::Kind::Bool) {
        throw InputError(what + ": malformed .npy header ('fortran_order' is not True or False)");
    }
    if (shape->kind != PyValue::Kind::Seq) {
        throw InputError(what + ": malformed .npy header ('shape' is not a tuple)");
    }
    Header h;
    h.descr = descr->str;
    h.fortranOrder = fortran->flag;
    for (const PyValue& s : shape->items) {
        if (s.kind != PyValue::Kind::Int) {
            throw InputError(what + ": malformed .npy header ('shape' holds a non-integer)");
        }
        h.shape.push_back(s.num);
    }
    h.dataOffset = end;
    return h;
}

Header readHeader(int fd, std::uint64_t fileSize, const std::string& what)
{
    std::vector<std::byte> bytes(static_cast<std::size_t>(std::min<std::uint64_t>(fileSize, kPreambleBytes)));
    bytes.resize(posix::preadSome(fd, bytes.data(), bytes.size(), 0, what));
    const std::size_t end = headerEnd(bytes, fileSize, what);
    bytes.resize(end);
    posix::preadAll(fd, bytes.data(), end, 0, what);
    return parseHeader(bytes, fileSize, what);
}

DType scalarType(const std::string& descr, bool& swap, const std::string& what)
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


std::string shapeText(std::span<const std::int64_t> shape)
{
    std::string s = "(";
    for (std::size_t i = 0; i < shape.size(); ++i) {
        if (i > 0) {
            s += ", ";
        }
        s += std::to_string(shape[i]);
    }
    return s + (shape.size() == 1 ? ",)" : ")");
}

std::string headerBytes(std::string_view descr, std::span<const std::int64_t> shape)
{
    std::string dict = "{'descr': '";
    dict += descr;
    dict += "', 'fortran_order': False, 'shape': ";
    dict += shapeText(shape);
    dict += ", }";
    // magic (6) + version (2) + header length (2) + dict + padding + '\n': a multiple of 64.
    const std::size_t unpadded = 10 + dict.size() + 1;
    dict.append((unpadded + 63) / 64 * 64 - unpadded, ' ');
    dict += '\n';
    std::string out("\x93NUMPY\x01\x00", 8);
    out += char(dict.size() & 0xff);
    out += char((dict.size() >> 8) & 0xff);
    return out + dict;
}

} // namespace vx::storage::npy
