/// @file stages/image_io.cpp
/// @brief PNG output (libpng's simplified API) and NumPy .npy output and input (the header is
///        storage/npy's); every write is a pipeline::AtomicFile. Host compilers only.
#include "stages/image_io.hpp"

#include <png.h>

#include <algorithm>
#include <bit>
#include <cctype>
#include <climits>
#include <cmath>
#include <cstring>
#include <filesystem>

#include "pipeline/atomic_file.hpp"
#include "pipeline/error.hpp"
#include "storage/npy.hpp"
#include "storage/posix_file.hpp"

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

void writePng(pipeline::AtomicFile& file, const ImageRGBA& image, const Background& background)
{
    const std::size_t pixels = std::size_t(image.width) * std::size_t(image.height);
    const std::size_t channels = background ? 3 : 4;
    std::vector<png_byte> bytes(pixels * channels);
    for (std::size_t i = 0; i < pixels; ++i) {
        const float* p = &image.rgba[4 * i];
        png_byte* out = &bytes[channels * i];
        if (background) {
            const float transmit = 1.0f - p[3];
            for (std::size_t c = 0; c < 3; ++c) {
                out[c] = toByte(p[c] + transmit * (*background)[c]);
            }
        } else {
            // PNG's alpha is straight: un-premultiply (a color channel never exceeds alpha
            // beyond rounding, and toByte clamps what it does).
            const float a = p[3];
            for (std::size_t c = 0; c < 3; ++c) {
                out[c] = a > 0.0f ? toByte(p[c] / a) : png_byte(0);
            }
            out[3] = toByte(a);
        }
    }

    png_image png;
    std::memset(&png, 0, sizeof png);
    png.version = PNG_IMAGE_VERSION;
    png.width = png_uint_32(image.width);
    png.height = png_uint_32(image.height);
    png.format = background ? PNG_FORMAT_RGB : PNG_FORMAT_RGBA;
    // The simplified API catches libpng's longjmp errors itself and reports them here, so no
    // setjmp frame has to live among C++ objects. (Its sRGB formats are not premultiplied.)
    if (png_image_write_to_stdio(&png, file.stream(), 0, bytes.data(), 0, nullptr) == 0) {
        const std::string message = png.message;
        png_image_free(&png);
        failIo(file.target().string(), "cannot write: PNG: " + message);
    }
}

void writeNpy(pipeline::AtomicFile& file, const ImageRGBA& image)
{
    const std::int64_t shape[3] = {image.height, image.width, 4};
    const std::string header = storage::npy::headerBytes("<f4", shape);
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

void writeImage(pipeline::AtomicFile& file, const ImageRGBA& image, Background background)
{
    const ImageFormat format = imageFormatFor(file.target().string());
    checkImage(image);
    if (format == ImageFormat::PNG) {
        writePng(file, image, background);
    } else {
        writeNpy(file, image);
    }
}

void writeImage(const std::string& path, const ImageRGBA& image, Background background)
{
    imageFormatFor(path);
    pipeline::AtomicFile file(path);
    writeImage(file, image, background);
    file.commit();
}

ImageRGBA readNpyImage(const std::string& path)
{
    const storage::posix::InputFile in = storage::posix::openInput(path);
    const storage::npy::Header header = storage::npy::readHeader(in.fd.get(), std::uint64_t(in.size), path);
    if (header.descr != "<f4") {
        failInput(path, "dtype '" + header.descr + "', need '<f4' (little-endian float32)");
    }
    if (header.fortranOrder) {
        failInput(path, "fortran_order is True, need C order");
    }
    const std::string shape = storage::npy::shapeText(header.shape);
    if (header.shape.size() != 3 || header.shape[2] != 4) {
        failInput(path, "shape " + shape + ", need (height, width, 4)");
    }
    const std::int64_t height = header.shape[0];
    const std::int64_t width = header.shape[1];
    if (height < 1 || width < 1 || height > INT_MAX || width > INT_MAX) {
        failInput(path, "shape " + shape + " is not a usable image size");
    }
    const std::uint64_t available = std::uint64_t(in.size) - header.dataOffset;
    const std::uint64_t values = std::uint64_t(height) * std::uint64_t(width) * 4;
    if (values > available / sizeof(float) || values * sizeof(float) != available) {
        failInput(path, "holds " + std::to_string(available) + " data bytes, shape " + shape + " needs " +
                            std::to_string(values) + " float32 values");
    }
    ImageRGBA image{int(width), int(height)};
    storage::posix::preadAll(in.fd.get(), image.rgba.data(), values * sizeof(float), std::int64_t(header.dataOffset), path);
    if constexpr (std::endian::native != std::endian::little) {
        for (float& v : image.rgba) {
            const std::uint32_t bits = std::bit_cast<std::uint32_t>(v);
            v = std::bit_cast<float>((bits >> 24) | ((bits >> 8) & 0xff00u) | ((bits << 8) & 0xff0000u) | (bits << 24));
        }
    }
    return image;
}

} // namespace vx::stages
