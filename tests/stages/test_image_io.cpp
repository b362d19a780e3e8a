/// @file tests/stages/test_image_io.cpp
/// @brief Image output and input: NPY round trips and NumPy compatibility, PNG compositing,
///        and atomic writes that leave nothing behind on failure.
#include "stages/image_io.hpp"

#include "pipeline/error.hpp"
#include "../scratch_dir.hpp"

#include <doctest/doctest.h>

#include <png.h>

#include <sys/resource.h>

#include <csignal>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#ifndef VX_TEST_DATA_DIR
#  error "VX_TEST_DATA_DIR must name a scratch folder"
#endif

namespace fs = std::filesystem;
using vx::stages::ImageFormat;
using vx::stages::ImageRGBA;
using vx::stages::imageFormatFor;
using vx::stages::readNpyImage;
using vx::stages::writeImage;

namespace {

/// A fresh, empty scratch folder per test case.
fs::path scratch(const char* name)
{
    return vx::test::scratchDir(fs::path("image_io_scratch") / name);
}

std::string readBytes(const fs::path& path)
{
    std::ifstream in(path, std::ios::binary);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void writeBytes(const fs::path& path, const std::string& bytes)
{
    std::ofstream out(path, std::ios::binary);
    out.write(bytes.data(), std::streamsize(bytes.size()));
}

/// Every entry of `dir`, dot files (our temporaries) included.
std::size_t countEntries(const fs::path& dir)
{
    return std::size_t(std::distance(fs::directory_iterator(dir), fs::directory_iterator()));
}

ImageRGBA testImage(int w, int h)
{
    ImageRGBA image(w, h);
    for (std::size_t i = 0; i < image.rgba.size(); ++i) {
        // Distinct values including negatives, > 1 and non-terminating binary fractions.
        image.rgba[i] = float(i) * 0.1f - 1.5f;
    }
    return image;
}

/// Pseudo-random pixels in [0, 1]: PNG cannot compress them much.
ImageRGBA noiseImage(int w, int h)
{
    ImageRGBA image(w, h);
    std::uint32_t state = 12345;
    for (float& v : image.rgba) {
        state = state * 1664525u + 1013904223u;
        v = float(state >> 8) / float(1u << 24);
    }
    return image;
}

/// A hand-made NPY file: version `major`, header dict `dict` (padded), then `data`.
std::string npyFile(int major, const std::string& dict, const std::string& data)
{
    std::string header = dict;
    const std::size_t prefix = major == 1 ? 10 : 12;
    while ((prefix + header.size() + 1) % 64 != 0) {
        header += ' ';
    }
    header += '\n';
    std::string out("\x93NUMPY", 6);
    out += char(major);
    out += char(0);
    const std::size_t n = header.size();
    out += char(n & 0xff);
    out += char((n >> 8) & 0xff);
    if (major != 1) {
        out += char((n >> 16) & 0xff);
        out += char((n >> 24) & 0xff);
    }
    return out + header + data;
}

std::string floatBytes(std::size_t count)
{
    std::string data(count * 4, '\0');
    for (std::size_t i = 0; i < count; ++i) {
        const float v = float(i) + 0.5f;
        std::memcpy(&data[4 * i], &v, 4); // little-endian hosts only, like the CI machines
    }
    return data;
}

bool pythonHasNumpy()
{
    return std::system("/usr/bin/python3 -c 'import numpy' >/dev/null 2>&1") == 0;
}

std::string inputErrorOf(const std::string& path)
{
    try {
        readNpyImage(path);
    } catch (const vx::InputError& e) {
        return e.what();
    } catch (const std::exception& e) {
        FAIL("expected vx::InputError, got: " << e.what());
    }
    FAIL("expected vx::InputError for " << path);
    return {};
}

} // namespace

//! The output format follows the extension, case-insensitively; anything else is the user's error.
TEST_CASE("Image formats are chosen by extension")
{
    CHECK(imageFormatFor("frame.png") == ImageFormat::PNG);
    CHECK(imageFormatFor("out/FRAME.PNG") == ImageFormat::PNG);
    CHECK(imageFormatFor("frame.npy") == ImageFormat::NPY);
    CHECK(imageFormatFor("a.b/Frame.Npy") == ImageFormat::NPY);
    CHECK_THROWS_WITH_AS(imageFormatFor("frame.jpg"), doctest::Contains("frame.jpg"), vx::InputError);
    CHECK_THROWS_AS(imageFormatFor("frame"), vx::InputError);
}

//! NPY keeps every float bit, in the documented (height, width, 4) layout with a 64-byte aligned header.
TEST_CASE("NPY images round-trip exactly")
{
    const fs::path dir = scratch("npy_round_trip");
    const ImageRGBA image = testImage(5, 3);
    const std::string path = (dir / "frame.npy").string();
    writeImage(path, image, std::array<float, 3>{1.0f, 1.0f, 1.0f});

    const ImageRGBA back = readNpyImage(path);
    CHECK(back.width == 5);
    CHECK(back.height == 3);
    REQUIRE(back.rgba.size() == image.rgba.size());
    CHECK(std::memcmp(back.rgba.data(), image.rgba.data(), image.rgba.size() * sizeof(float)) == 0);

    const std::string bytes = readBytes(path);
    REQUIRE(bytes.size() > 10);
    CHECK(bytes.compare(0, 8, std::string("\x93NUMPY\x01\x00", 8)) == 0);
    const std::size_t headerLength = std::size_t(std::uint8_t(bytes[8])) | (std::size_t(std::uint8_t(bytes[9])) << 8);
    CHECK((10 + headerLength) % 64 == 0);
    CHECK(bytes[10 + headerLength - 1] == '\n');
    CHECK(bytes.size() == 10 + headerLength + image.rgba.size() * 4);
    CHECK(bytes.find("'shape': (3, 5, 4)") != std::string::npos);
    CHECK(countEntries(dir) == 1); // no temporary left beside it
}

//! NumPy itself must accept our files and we must accept NumPy's (the `compare` tool and users' scripts).
TEST_CASE("NPY files interoperate with NumPy")
{
    if (!pythonHasNumpy()) {
        MESSAGE("skipped: /usr/bin/python3 has no numpy");
        return;
    }
    const fs::path dir = scratch("npy_numpy");
    SUBCASE("numpy.load reads what writeImage wrote")
    {
        ImageRGBA image(5, 3);
        image.rgba[4 * (1 * 5 + 2) + 3] = 0.375f; // pixel x = 2, y = 1, alpha
        const std::string path = (dir / "ours.npy").string();
        writeImage(path, image, std::array<float, 3>{0.0f, 0.0f, 0.0f});
        const std::string command = "/usr/bin/python3 -c \"import numpy; a = numpy.load('" + path +
                                    "'); assert a.shape == (3, 5, 4), a.shape; assert a.dtype == numpy.float32; "
                                    "assert a[1, 2, 3] == 0.375; assert a.sum() == 0.375\"";
        CHECK(std::system(command.c_str()) == 0);
    }
    SUBCASE("readNpyImage reads what numpy.save wrote")
    {
        const std::string path = (dir / "theirs.npy").string();
        const std::string command = "/usr/bin/python3 -c \"import numpy; numpy.save('" + path +
                                    "', numpy.arange(24, dtype='<f4').reshape(2, 3, 4) + 0.5)\"";
        REQUIRE(std::system(command.c_str()) == 0);
        const ImageRGBA image = readNpyImage(path);
        CHECK(image.width == 3);
        CHECK(image.height == 2);
        for (std::size_t i = 0; i < image.rgba.size(); ++i) {
            CHECK(image.rgba[i] == float(i) + 0.5f);
        }
    }
}

//! Version 2 headers (4-byte length) are read; wrong dtype, order, shape, size or magic are
//! InputErrors that name the file.
TEST_CASE("readNpyImage checks the NPY header")
{
    const fs::path dir = scratch("npy_header");
    const std::string good = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 1, 4), }";

    const fs::path v2 = dir / "v2.npy";
    writeBytes(v2, npyFile(2, good, floatBytes(8)));
    const ImageRGBA image = readNpyImage(v2.string());
    CHECK(image.width == 1);
    CHECK(image.height == 2);
    CHECK(image.rgba[7] == 7.5f);

    struct Case {
        const char* file;
        std::string bytes;
        const char* problem;
    };
    const Case cases[] = {
        {"f8.npy", npyFile(1, "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 1, 4), }", floatBytes(16)),
         "dtype '<f8'"},
        {"fortran.npy", npyFile(1, "{'descr': '<f4', 'fortran_order': True, 'shape': (2, 1, 4), }", floatBytes(8)),
         "fortran_order"},
        {"flat.npy", npyFile(1, "{'descr': '<f4', 'fortran_order': False, 'shape': (8,), }", floatBytes(8)),
         "shape (8,)"},
        {"rgb.npy", npyFile(1, "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 1, 3), }", floatBytes(6)),
         "shape (2, 1, 3)"},
        {"short.npy", npyFile(1, good, floatBytes(7)), "data bytes"},
        {"magic.npy", std::string("PK\x03\x04 not numpy at all"), "not a NumPy .npy file"},
        {"garbage_header.npy", npyFile(1, "{'descr': '<f4', 'fortran_order': maybe}", ""), "malformed .npy header"},
    };
    for (const Case& c : cases) {
        CAPTURE(c.file);
        const fs::path path = dir / c.file;
        writeBytes(path, c.bytes);
        const std::string message = inputErrorOf(path.string());
        CHECK(message.find(path.string() + ": ") == 0);
        CHECK(message.find(c.problem) != std::string::npos);
    }
    CHECK_THROWS_WITH_AS(readNpyImage((dir / "missing.npy").string()), doctest::Contains("missing.npy"),
                         vx::InputError);
}

//! PNG output is 8-bit RGB, composited over the background and rounded, and readable by libpng.
TEST_CASE("PNG images composite over the background")
{
    const fs::path dir = scratch("png");
    ImageRGBA image(2, 2);
    auto set = [&](int x, int y, float r, float g, float b, float a) {
        float* p = &image.rgba[std::size_t(4 * (y * image.width + x))];
        p[0] = r;
        p[1] = g;
        p[2] = b;
        p[3] = a;
    };
    set(0, 0, 0.0f, 0.0f, 0.0f, 0.0f);    // transparent: the background
    set(1, 0, 0.25f, 0.0f, 0.5f, 0.5f);   // premultiplied, half covered
    set(0, 1, 1.0f, 0.5f, 0.0f, 1.0f);    // opaque
    set(1, 1, 3.0f, -1.0f, 0.999f, 1.0f); // out of range: clamped
    const std::array<float, 3> background = {0.2f, 0.4f, 0.6f};
    const std::string path = (dir / "frame.png").string();
    writeImage(path, image, background);
    CHECK(countEntries(dir) == 1);

    png_image png;
    std::memset(&png, 0, sizeof png);
    png.version = PNG_IMAGE_VERSION;
    REQUIRE(png_image_begin_read_from_file(&png, path.c_str()) != 0);
    CHECK(png.width == 2);
    CHECK(png.height == 2);
    CHECK((png.format & PNG_FORMAT_FLAG_ALPHA) == 0);
    CHECK((png.format & PNG_FORMAT_FLAG_COLOR) != 0);
    png.format = PNG_FORMAT_RGB;
    std::vector<png_byte> pixels(PNG_IMAGE_SIZE(png));
    REQUIRE(png_image_finish_read(&png, nullptr, pixels.data(), 0, nullptr) != 0);

    auto pixel = [&](int x, int y) {
        const png_byte* p = &pixels[std::size_t(3 * (y * 2 + x))];
        return std::array<int, 3>{p[0], p[1], p[2]};
    };
    CHECK(pixel(0, 0) == std::array<int, 3>{51, 102, 153});  // round(0.2 * 255) ...
    CHECK(pixel(1, 0) == std::array<int, 3>{89, 51, 204});   // 0.25 + 0.5 * 0.2 = 0.35 -> 89.25
    CHECK(pixel(0, 1) == std::array<int, 3>{255, 128, 0});   // 0.5 * 255 = 127.5 rounds up
    CHECK(pixel(1, 1) == std::array<int, 3>{255, 0, 255});   // 0.999 * 255 = 254.7 -> 255
}

//! Without a background (--background none) the PNG is 8-bit RGBA with straight alpha, as PNG
//! defines it: color = premultiplied color / alpha, alpha as is, both rounded and clamped.
TEST_CASE("PNG images without a background keep their transparency as straight RGBA")
{
    const fs::path dir = scratch("png_rgba");
    ImageRGBA image(2, 2);
    const float values[4][4] = {{0.0f, 0.0f, 0.0f, 0.0f},     // transparent
                                {0.25f, 0.0f, 0.5f, 0.5f},    // half covered: straight (0.5, 0, 1)
                                {0.1f, 0.05f, 0.0f, 0.2f},    // straight (0.5, 0.25, 0)
                                {0.3f, 0.31f, -1.0f, 0.3f}};  // rounding past alpha: clamped
    std::memcpy(image.rgba.data(), values, sizeof values);
    const std::string path = (dir / "frame.png").string();
    writeImage(path, image, std::nullopt);

    png_image png;
    std::memset(&png, 0, sizeof png);
    png.version = PNG_IMAGE_VERSION;
    REQUIRE(png_image_begin_read_from_file(&png, path.c_str()) != 0);
    CHECK((png.format & PNG_FORMAT_FLAG_ALPHA) != 0);
    CHECK((png.format & PNG_FORMAT_FLAG_COLOR) != 0);
    png.format = PNG_FORMAT_RGBA;
    std::vector<png_byte> pixels(PNG_IMAGE_SIZE(png));
    REQUIRE(png_image_finish_read(&png, nullptr, pixels.data(), 0, nullptr) != 0);
    const auto pixel = [&](int i) { return std::array<int, 4>{pixels[4 * i], pixels[4 * i + 1], pixels[4 * i + 2], pixels[4 * i + 3]}; };
    CHECK(pixel(0) == std::array<int, 4>{0, 0, 0, 0});
    CHECK(pixel(1) == std::array<int, 4>{128, 0, 255, 128});  // 127.5 rounds up
    CHECK(pixel(2) == std::array<int, 4>{128, 64, 0, 51});    // 0.25 * 255 = 63.75, 0.2 * 255 = 51
    CHECK(pixel(3) == std::array<int, 4>{255, 255, 0, 77});   // 1.033 clamps; 76.5 rounds up
}

//! A wrong output folder is the user's mistake, reported with the path, and creates nothing.
TEST_CASE("Writing into a missing folder is an InputError and leaves no file")
{
    const fs::path dir = scratch("missing_folder");
    const ImageRGBA image = testImage(2, 2);
    for (const char* name : {"frame.npy", "frame.png"}) {
        const fs::path path = dir / "not_there" / name;
        CHECK_THROWS_WITH_AS(writeImage(path.string(), image, std::array<float, 3>{0, 0, 0}), doctest::Contains(path.string().c_str()),
                             vx::InputError);
        CHECK(!fs::exists(path));
    }
    CHECK(countEntries(dir) == 0);

    // A file where the folder should be.
    writeBytes(dir / "plain_file", "x");
    CHECK_THROWS_AS(writeImage((dir / "plain_file" / "frame.npy").string(), image, std::array<float, 3>{0, 0, 0}), vx::InputError);
    CHECK(countEntries(dir) == 1);
}

//! Atomicity: when the write fails after the temporary file exists, neither the target nor the
//! temporary survives, and an existing target is left untouched.
TEST_CASE("A failed write leaves no temporary file behind")
{
    const fs::path dir = scratch("failed_write");
    const ImageRGBA image = testImage(64, 64); // 64 KiB of data

    SUBCASE("the target is a folder, so the final rename fails")
    {
        fs::create_directory(dir / "frame.npy");
        CHECK_THROWS_AS(writeImage((dir / "frame.npy").string(), image, std::array<float, 3>{0, 0, 0}), vx::InputError);
        CHECK(fs::is_directory(dir / "frame.npy"));
        CHECK(countEntries(dir) == 1);
    }
    SUBCASE("the file size limit stops the data half-way")
    {
        const std::string previous = "previous contents";
        writeBytes(dir / "frame.npy", previous);
        writeBytes(dir / "frame.png", previous);

        // RLIMIT_FSIZE makes write() fail with EFBIG past 4 KiB; SIGXFSZ would kill us instead.
        rlimit saved{};
        REQUIRE(getrlimit(RLIMIT_FSIZE, &saved) == 0);
        const auto oldHandler = std::signal(SIGXFSZ, SIG_IGN);
        rlimit limited = saved;
        limited.rlim_cur = 4096;
        REQUIRE(setrlimit(RLIMIT_FSIZE, &limited) == 0);
        bool npyThrew = false;
        bool pngThrew = false;
        try {
            writeImage((dir / "frame.npy").string(), image, std::array<float, 3>{0, 0, 0});
        } catch (const vx::Error&) {
            npyThrew = true;
        }
        try {
            writeImage((dir / "frame.png").string(), noiseImage(256, 256), std::array<float, 3>{0, 0, 0});
        } catch (const vx::Error&) {
            pngThrew = true;
        }
        setrlimit(RLIMIT_FSIZE, &saved); // restore before any assertion can print
        std::signal(SIGXFSZ, oldHandler);

        CHECK(npyThrew);
        CHECK(pngThrew);
        CHECK(readBytes(dir / "frame.npy") == previous);
        CHECK(readBytes(dir / "frame.png") == previous);
        CHECK(countEntries(dir) == 2);
    }
}
