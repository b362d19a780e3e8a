/// @file stages/image_io.cpp
/// @brief PNG output (libpng's simplified API) and NumPy .npy output and input; every write goes
///        to a temporary file in the target's folder that is renamed into place when complete.
///        Host compilers only.
#include "stages/image_io.hpp"

#include "pipeline/error.hpp"

#include <png.h>

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <cctype>
#include <cerrno>
#include <climits>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>

namespace vx::stages {
namespace {

namespace fs = std::filesystem;

[[noreturn]] void failInput(const std::string& path, const std::string& problem)
{
    throw InputError(path + ": " + problem);
}

[[noreturn]] void failIo(const std::string& path, const std::string& problem)
{
    throw Error(path + ": " + problem);
}

std::string errnoText(int err)
{
    return std::strerror(err);
}

/// Folder errors are the user's (a wrong --output); anything after that is an I/O failure.
bool isPermissionError(int err)
{
    return err == EACCES || err == EPERM || err == EROFS;
}

/// One atomic write: a temporary file "<dir>/.<name>.tmp-<pid>-<n>" beside the target, renamed
/// over it by commit(). Until then the destructor closes and removes the temporary file, so
/// any failure, thrown from anywhere, leaves neither a partial target nor a stray temporary.
class AtomicFile {
public:
    explicit AtomicFile(const std::string& path) : m_label(path), m_target(path)
    {
        if (!m_target.has_filename()) {
            failInput(m_label, "names a folder, need a file name");
        }
        fs::path dir = m_target.parent_path();
        if (dir.empty()) {
            dir = ".";
        }
        std::error_code ec;
        const fs::file_status status = fs::status(dir, ec);
        if (!fs::exists(status)) {
            failInput(m_label, "folder " + dir.string() + " does not exist");
        }
        if (!fs::is_directory(status)) {
            failInput(m_label, dir.string() + " is not a folder");
        }
        if (::access(dir.c_str(), W_OK) != 0) {
            failInput(m_label, "folder " + dir.string() + " is not writable: " + errnoText(errno));
        }

        static std::atomic<unsigned> counter{0};
        std::string tempName = ".";
        tempName += m_target.filename().string();
        tempName += ".tmp-" + std::to_string(::getpid()) + "-" + std::to_string(counter.fetch_add(1));
        m_temp = dir / tempName;
        const int fd = ::open(m_temp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
        if (fd < 0) {
            const int err = errno;
            if (isPermissionError(err)) {
                failInput(m_label, "folder " + dir.string() + " is not writable: " + errnoText(err));
            }
            failIo(m_label, "cannot create temporary file " + m_temp.string() + ": " + errnoText(err));
        }
        m_file = ::fdopen(fd, "wb");
        if (m_file == nullptr) {
            const int err = errno;
            ::close(fd);
            ::unlink(m_temp.c_str());
            failIo(m_label, "cannot open temporary file: " + errnoText(err));
        }
    }

    AtomicFile(const AtomicFile&) = delete;
    AtomicFile& operator=(const AtomicFile&) = delete;

    ~AtomicFile()
    {
        // Nothrow cleanup: the results are deliberately ignored, there is nothing left to do.
        if (m_file != nullptr) {
            std::fclose(m_file);
        }
        if (!m_committed) {
            ::unlink(m_temp.c_str());
        }
    }

    std::FILE* stream() const noexcept { return m_file; }
    const std::string& label() const noexcept { return m_label; }

    void write(const void* data, std::size_t size)
    {
        if (size != 0 && std::fwrite(data, 1, size, m_file) != size) {
            failIo(m_label, "write failed: " + errnoText(errno));
        }
    }

    /// Flushes and syncs the temporary file, then renames it over the target.
    void commit()
    {
        if (std::fflush(m_file) != 0 || std::ferror(m_file)) {
            failIo(m_label, "write failed: " + errnoText(errno));
        }
        if (::fsync(::fileno(m_file)) != 0) {
            failIo(m_label, "fsync failed: " + errnoText(errno));
        }
        std::FILE* file = m_file;
        m_file = nullptr;
        if (std::fclose(file) != 0) {
            failIo(m_label, "close failed: " + errnoText(errno));
        }
        if (std::rename(m_temp.c_str(), m_target.c_str()) != 0) {
            const int err = errno;
            if (err == EISDIR || err == ENOTEMPTY || err == EEXIST) {
                failInput(m_label, "is a folder");
            }
            if (isPermissionError(err)) {
                failInput(m_label, "cannot replace: " + errnoText(err));
            }
            failIo(m_label, "cannot rename the temporary file into place: " + errnoText(err));
        }
        m_committed = true;
    }

private:
    std::string m_label; ///< the path as the caller gave it, for messages
    fs::path m_target;
    fs::path m_temp;
    std::FILE* m_file = nullptr;
    bool m_committed = false;
};

void checkImage(const ImageRGBA& image)
{
    VX_CHECK(image.width > 0 && image.height > 0);
    VX_CHECK(image.rgba.size() == std::size_t(image.width) * std::size_t(image.height) * 4);
}

png_byte toByte(float v)
{
    if (!(v > 0.0f)) { // also NaN
        return 0;
    }
    if (v >= 1.0f) {
        return 255;
    }
    return png_byte(std::lround(v * 255.0f));
}

void writePng(AtomicFile& file, const ImageRGBA& image, std::array<float, 3> background)
{
    const std::size_t pixels = std::size_t(image.width) * std::size_t(image.height);
    std::vector<png_byte> rgb(pixels * 3);
    for (std::size_t i = 0; i < pixels; ++i) {
        const float* p = &image.rgba[4 * i];
        const float transmit = 1.0f - p[3];
        for (int c = 0; c < 3; ++c) {
            rgb[3 * i + std::size_t(c)] = toByte(p[c] + transmit * background[std::size_t(c)]);
        }
    }

    png_image png;
    std::memset(&png, 0, sizeof png);
    png.version = PNG_IMAGE_VERSION;
    png.width = png_uint_32(image.width);
    png.height = png_uint_32(image.height);
    png.format = PNG_FORMAT_RGB;
    // The simplified API catches libpng's longjmp errors itself and reports them here, so no
    // setjmp frame has to live among C++ objects.
    if (png_image_write_to_stdio(&png, file.stream(), 0, rgb.data(), 0, nullptr) == 0) {
        const std::string message = png.message;
        png_image_free(&png);
        failIo(file.label(), "PNG write failed: " + message);
    }
}

/// NPY 1.0 header for float32 (height, width, 4) in C order.
std::string npyHeader(int height, int width)
{
    std::string dict = "{'descr': '<f4', 'fortran_order': False, 'shape': (" + std::to_string(height) + ", " +
                       std::to_string(width) + ", 4), }";
    // magic (6) + version (2) + header length (2) + dict + padding + '\n': a multiple of 64.
    const std::size_t unpadded = 10 + dict.size() + 1;
    dict.append((unpadded + 63) / 64 * 64 - unpadded, ' ');
    dict += '\n';
    std::string out("\x93NUMPY\x01\x00", 8);
    out += char(dict.size() & 0xff);
    out += char((dict.size() >> 8) & 0xff);
    return out + dict;
}

void writeNpy(AtomicFile& file, const ImageRGBA& image)
{
    const std::string header = npyHeader(image.height, image.width);
    file.write(header.data(), header.size());
    if constexpr (std::endian::native == std::endian::little) {
        file.write(image.rgba.data(), image.rgba.size() * sizeof(float));
    } else {
        std::vector<std::uint32_t> swapped(image.rgba.size());
        for (std::size_t i = 0; i < swapped.size(); ++i) {
            const std::uint32_t bits = std::bit_cast<std::uint32_t>(image.rgba[i]);
            swapped[i] = (bits >> 24) | ((bits >> 8) & 0xff00u) | ((bits << 8) & 0xff0000u) | (bits << 24);
        }
        file.write(swapped.data(), swapped.size() * sizeof(std::uint32_t));
    }
}

// ---- NPY header parsing ---------------------------------------------------------------------

struct NpyHeader {
    std::string descr;
    bool fortranOrder = false;
    bool hasDescr = false, hasFortranOrder = false, hasShape = false;
    std::vector<long long> shape;
};

/// The header is a Python dict literal; NumPy writes exactly three keys with string, bool and
/// tuple-of-int values, so a small parser of those forms suffices.
class NpyHeaderParser {
public:
    NpyHeaderParser(const std::string& text, const std::string& path) : m_text(text), m_path(path) {}

    NpyHeader parse()
    {
        NpyHeader header;
        expect('{');
        while (true) {
            skipSpace();
            if (peek() == '}') {
                break;
            }
            const std::string key = parseString();
            expect(':');
            if (key == "descr") {
                header.descr = parseString();
                header.hasDescr = true;
            } else if (key == "fortran_order") {
                header.fortranOrder = parseBool();
                header.hasFortranOrder = true;
            } else if (key == "shape") {
                header.shape = parseShape();
                header.hasShape = true;
            } else {
                bad("unexpected header key '" + key + "'");
            }
            skipSpace();
            if (peek() == ',') {
                ++m_pos;
            } else if (peek() != '}') {
                bad("malformed header");
            }
        }
        if (!header.hasDescr || !header.hasFortranOrder || !header.hasShape) {
            bad("header lacks descr, fortran_order or shape");
        }
        return header;
    }

private:
    [[noreturn]] void bad(const std::string& problem) const { failInput(m_path, "not a valid .npy file: " + problem); }

    char peek() const { return m_pos < m_text.size() ? m_text[m_pos] : '\0'; }

    void skipSpace()
    {
        while (m_pos < m_text.size() && (m_text[m_pos] == ' ' || m_text[m_pos] == '\t' || m_text[m_pos] == '\n')) {
            ++m_pos;
        }
    }

    void expect(char c)
    {
        skipSpace();
        if (peek() != c) {
            bad(std::string("expected '") + c + "' in header");
        }
        ++m_pos;
    }

    std::string parseString()
    {
        skipSpace();
        const char quote = peek();
        if (quote != '\'' && quote != '"') {
            bad("expected a quoted string in header");
        }
        const std::size_t end = m_text.find(quote, m_pos + 1);
        if (end == std::string::npos) {
            bad("unterminated string in header");
        }
        std::string out = m_text.substr(m_pos + 1, end - m_pos - 1);
        m_pos = end + 1;
        return out;
    }

    bool parseBool()
    {
        skipSpace();
        if (m_text.compare(m_pos, 4, "True") == 0) {
            m_pos += 4;
            return true;
        }
        if (m_text.compare(m_pos, 5, "False") == 0) {
            m_pos += 5;
            return false;
        }
        bad("fortran_order is neither True nor False");
    }

    std::vector<long long> parseShape()
    {
        expect('(');
        std::vector<long long> shape;
        while (true) {
            skipSpace();
            if (peek() == ')') {
                ++m_pos;
                return shape;
            }
            long long value = 0;
            int digits = 0;
            while (peek() >= '0' && peek() <= '9') {
                if (++digits > 18) {
                    bad("shape value too large");
                }
                value = value * 10 + (peek() - '0');
                ++m_pos;
            }
            if (digits == 0) {
                bad("shape is not a tuple of integers");
            }
            shape.push_back(value);
            skipSpace();
            if (peek() == ',') {
                ++m_pos;
            } else if (peek() != ')') {
                bad("shape is not a tuple of integers");
            }
        }
    }

    const std::string& m_text;
    const std::string& m_path;
    std::size_t m_pos = 0;
};

std::string shapeText(const std::vector<long long>& shape)
{
    std::string out = "(";
    for (std::size_t i = 0; i < shape.size(); ++i) {
        out += (i ? ", " : "") + std::to_string(shape[i]);
    }
    return out + (shape.size() == 1 ? ",)" : ")");
}

} // namespace

ImageFormat imageFormatFor(const std::string& path)
{
    std::string ext = fs::path(path).extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
    if (ext == ".png") {
        return ImageFormat::PNG;
    }
    if (ext == ".npy") {
        return ImageFormat::NPY;
    }
    failInput(path, ext.empty() ? std::string("no image extension, need .png or .npy")
                                : "unsupported image extension \"" + ext + "\", need .png or .npy");
}

void writeImage(const std::string& path, const ImageRGBA& image, std::array<float, 3> background)
{
    const ImageFormat format = imageFormatFor(path);
    checkImage(image);
    AtomicFile file(path);
    if (format == ImageFormat::PNG) {
        writePng(file, image, background);
    } else {
        writeNpy(file, image);
    }
    file.commit();
}

ImageRGBA readNpyImage(const std::string& path)
{
    std::error_code ec;
    const fs::file_status status = fs::status(path, ec);
    if (!fs::exists(status)) {
        failInput(path, "no such file");
    }
    if (!fs::is_regular_file(status)) {
        failInput(path, "not a regular file");
    }
    std::ifstream in(path, std::ios::binary);
    if (!in) {
        failInput(path, "cannot open: " + errnoText(errno));
    }
    const std::uintmax_t fileSize = fs::file_size(path, ec);
    if (ec) {
        failIo(path, "cannot stat: " + ec.message());
    }

    unsigned char preamble[8] = {};
    if (!in.read(reinterpret_cast<char*>(preamble), 8) || std::memcmp(preamble, "\x93NUMPY", 6) != 0) {
        failInput(path, "not a NumPy .npy file (bad magic)");
    }
    const int major = preamble[6];
    std::size_t headerLength = 0;
    std::size_t prefix = 0;
    if (major == 1) {
        unsigned char len[2] = {};
        if (!in.read(reinterpret_cast<char*>(len), 2)) {
            failInput(path, "truncated .npy header");
        }
        headerLength = std::size_t(len[0]) | (std::size_t(len[1]) << 8);
        prefix = 10;
    } else if (major == 2 || major == 3) { // 3.0 differs from 2.0 only in allowing UTF-8
        unsigned char len[4] = {};
        if (!in.read(reinterpret_cast<char*>(len), 4)) {
            failInput(path, "truncated .npy header");
        }
        headerLength = std::size_t(len[0]) | (std::size_t(len[1]) << 8) | (std::size_t(len[2]) << 16) |
                       (std::size_t(len[3]) << 24);
        prefix = 12;
    } else {
        failInput(path, "unsupported .npy version " + std::to_string(major) + "." + std::to_string(preamble[7]));
    }
    if (prefix + headerLength > fileSize) {
        failInput(path, "truncated .npy header");
    }
    std::string text(headerLength, '\0');
    if (!in.read(text.data(), std::streamsize(headerLength))) {
        failInput(path, "truncated .npy header");
    }

    const NpyHeader header = NpyHeaderParser(text, path).parse();
    if (header.descr != "<f4") {
        failInput(path, "dtype '" + header.descr + "', need '<f4' (little-endian float32)");
    }
    if (header.fortranOrder) {
        failInput(path, "fortran_order is True, need C order");
    }
    if (header.shape.size() != 3 || header.shape[2] != 4) {
        failInput(path, "shape " + shapeText(header.shape) + ", need (height, width, 4)");
    }
    const long long height = header.shape[0];
    const long long width = header.shape[1];
    if (height < 1 || width < 1 || height > INT_MAX || width > INT_MAX) {
        failInput(path, "shape " + shapeText(header.shape) + " is not a usable image size");
    }
    const std::uintmax_t available = fileSize - (prefix + headerLength);
    const std::uintmax_t values = std::uintmax_t(height) * std::uintmax_t(width) * 4;
    if (values > available / sizeof(float) || values * sizeof(float) != available) {
        failInput(path, "holds " + std::to_string(available) + " data bytes, shape " + shapeText(header.shape) +
                            " needs " + std::to_string(values) + " float32 values");
    }

    ImageRGBA image{int(width), int(height)};
    if (!in.read(reinterpret_cast<char*>(image.rgba.data()), std::streamsize(values * sizeof(float)))) {
        failIo(path, "read failed");
    }
    if constexpr (std::endian::native != std::endian::little) {
        for (float& v : image.rgba) {
            const std::uint32_t bits = std::bit_cast<std::uint32_t>(v);
            v = std::bit_cast<float>((bits >> 24) | ((bits >> 8) & 0xff00u) | ((bits << 8) & 0xff0000u) | (bits << 24));
        }
    }
    return image;
}

} // namespace vx::stages
