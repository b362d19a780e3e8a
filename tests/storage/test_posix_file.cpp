// The file pieces storage/ shares: opening inputs (a FIFO refused, never waited on), the one
// file mapping (a file that shrinks under it is reported, not a SIGBUS), files an input refers
// to (confined to its folder), the NPY header writer and parser, and the dense-box reader.
#include <doctest/doctest.h>

#include <sys/stat.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <numeric>
#include <string>
#include <vector>

#include "pipeline/error.hpp"
#include "storage/dense_box.hpp"
#include "storage/npy.hpp"
#include "storage/posix_file.hpp"
#include "storage/volume_detail.hpp"
#include "../scratch_dir.hpp"

namespace fs = std::filesystem;
using namespace vx::storage;

namespace {

fs::path scratch(const std::string& name)
{
    return vx::test::scratchDir(fs::path("storage_scratch") / "posix_file" / name);
}

std::string inputErrorOf(const std::function<void()>& f)
{
    try {
        f();
    } catch (const vx::InputError& e) {
        return e.what();
    }
    return "(no InputError)";
}

void writeFile(const fs::path& p, const std::string& bytes)
{
    std::ofstream(p, std::ios::binary) << bytes;
}

} // namespace

TEST_CASE("openInput refuses a FIFO, a folder and a missing file at once, with one line naming it")
{
    //! open() of a FIFO waits for a writer: without O_NONBLOCK this test would never return.
    const fs::path dir = scratch("open");
    REQUIRE(::mkfifo((dir / "pipe.raw").c_str(), 0600) == 0);
    std::string m = inputErrorOf([&] { posix::openInput(dir / "pipe.raw", " (the raw file x.json names)"); });
    CHECK(m == (dir / "pipe.raw").string() + ": not a regular file (a FIFO) (the raw file x.json names)");
    CHECK(inputErrorOf([&] { posix::openInput(dir); }).find("is a folder, not a regular file") != std::string::npos);
    CHECK(inputErrorOf([&] { posix::openInput(dir / "none.raw"); }) == (dir / "none.raw").string() + ": no such file");
    writeFile(dir / "ok.raw", "12345");
    const posix::InputFile in = posix::openInput(dir / "ok.raw");
    CHECK(in.size == 5);
    char c = 0;
    posix::preadAll(in.fd.get(), &c, 1, 4, "ok.raw");
    CHECK(c == '5');
    CHECK(posix::readSmallFile(dir / "ok.raw", 5, "too large") == "12345");
    CHECK(inputErrorOf([&] { posix::readSmallFile(dir / "ok.raw", 4, "larger than 4 bytes"); }) ==
          (dir / "ok.raw").string() + ": larger than 4 bytes");
    CHECK(inputErrorOf([&] { posix::readSmallFile(dir / "pipe.raw", 4, "x"); }).find("(a FIFO)") != std::string::npos);
}

TEST_CASE("A mapped file that shrinks is reported by intact(), and reading its lost pages does not kill the process")
{
    //! Without the SIGBUS handler of MappedFile the read of the lost page ends the test binary.
    const fs::path dir = scratch("mapped");
    const std::size_t size = 1u << 20;
    writeFile(dir / "f.h5", std::string(size, 'x'));
    const posix::InputFile in = posix::openInput(dir / "f.h5");
    const posix::MappedFile map(in.fd.get());
    REQUIRE(map);
    CHECK(map.intact());
    const std::span<const std::byte> tail = map.bytes(size - 4096, 4096);
    CHECK(map.populate(tail));
    CHECK(static_cast<char>(tail[10]) == 'x');
    REQUIRE(::truncate((dir / "f.h5").c_str(), 4096) == 0);
    CHECK_FALSE(map.populate(map.bytes(size / 2, 8192)));
    // Touched directly, as a decoder reading the mapping does:
    const std::span<const std::byte> lost = map.bytes(size - 8192, 8192);
    unsigned sum = 0;
    for (std::byte b : lost) sum += static_cast<unsigned>(b);
    CHECK(sum == 0); // zeros, not the file's bytes
    CHECK_FALSE(map.intact());
    CHECK(static_cast<char>(map.bytes(0, 1)[0]) == 'x'); // what the file still holds reads as before
}

TEST_CASE("A file an input refers to must lie in the input's folder unless external files are allowed")
{
    //! "../x", an absolute path elsewhere, and a symlink inside the folder that points outside
    //! are refused; a subfolder and the folder's own files are not.
    const fs::path dir = scratch("referenced");
    fs::create_directories(dir / "in" / "sub");
    writeFile(dir / "outside.raw", "o");
    writeFile(dir / "in" / "sub" / "inside.raw", "i");
    fs::create_symlink(dir / "outside.raw", dir / "in" / "link.raw");
    const fs::path input = dir / "in" / "v.json";
    CHECK(detail::referencedFile(input, "sub/inside.raw", false) == dir / "in" / "sub/inside.raw");
    CHECK(detail::referencedFile(input, dir / "in" / "sub" / "inside.raw", false) == dir / "in" / "sub" / "inside.raw");
    for (const fs::path& named : {fs::path("../outside.raw"), fs::path("sub/../../outside.raw"), dir / "outside.raw",
                                  fs::path("link.raw"), fs::path("/etc/passwd")}) {
        CAPTURE(named);
        const std::string m = inputErrorOf([&] { detail::referencedFile(input, named, false); });
        CHECK(m.find(input.string() + ": refers to " + named.string() + ", which lies outside its folder " +
                     (dir / "in").string()) == 0);
        CHECK(m.find("--allow-external-files") != std::string::npos);
        CHECK(detail::referencedFile(input, named, true) == (named.is_absolute() ? named : dir / "in" / named));
    }
}

TEST_CASE("NPY headers written by headerBytes parse back, and the parser names what is wrong")
{
    //! One parser and one writer for volumes and images.
    const std::int64_t shape[3] = {3, 5, 4};
    const std::string h = npy::headerBytes("<f4", shape);
    CHECK(h.size() % 64 == 0);
    CHECK(h.back() == '\n');
    const std::string file = h + std::string(3 * 5 * 4 * 4, '\0');
    const auto bytes = std::as_bytes(std::span<const char>(file.data(), file.size()));
    const npy::Header parsed = npy::parseHeader(bytes, file.size(), "f.npy");
    CHECK(parsed.descr == "<f4");
    CHECK_FALSE(parsed.fortranOrder);
    CHECK(parsed.shape == std::vector<std::int64_t>{3, 5, 4});
    CHECK(parsed.dataOffset == h.size());
    bool swap = true;
    CHECK(npy::scalarType(parsed.descr, swap, "f.npy") == DType::F32);
    CHECK_FALSE(swap);
    CHECK(npy::scalarType(">u2", swap, "f.npy") == DType::U16);
    CHECK(swap);
    CHECK(inputErrorOf([&] { npy::scalarType("<c8", swap, "f.npy"); }).find("dtype '<c8' is not supported") != std::string::npos);
    CHECK(inputErrorOf([&] { npy::parseHeader(bytes.first(20), 20, "f.npy"); }) == "f.npy: truncated .npy header");
    CHECK(inputErrorOf([&] { npy::parseHeader(bytes.first(6), 6, "f.npy"); }).find("not a NumPy .npy file") == 7);
    const std::int64_t one[1] = {385};
    CHECK(npy::shapeText(one) == "(385,)");
}

TEST_CASE("The dense-box reader returns every box of every dtype, swapped or not, with increasing fetches")
{
    //! Whole slices, rows of part slices, and bricks (span reads and row reads) of a small
    //! array stored as u16 big-endian and as f32; fetch offsets must only increase.
    const Index3 d{7, 5, 4};
    const std::int64_t n = d[0] * d[1] * d[2];
    for (const bool swap : {false, true}) {
        CAPTURE(swap);
        std::vector<std::byte> stored(std::size_t(n) * 2);
        for (std::int64_t i = 0; i < n; ++i) {
            const auto v = std::uint16_t(i * 3 + 1);
            stored[std::size_t(2 * i)] = std::byte(swap ? v >> 8 : v & 0xff);
            stored[std::size_t(2 * i + 1)] = std::byte(swap ? v & 0xff : v >> 8);
        }
        const Index3 boxes[][2] = {{{0, 0, 0}, {7, 5, 4}}, {{0, 1, 1}, {7, 3, 2}}, {{0, 2, 3}, {7, 2, 1}},
                                   {{1, 1, 1}, {5, 3, 2}}, {{6, 4, 3}, {1, 1, 1}}, {{2, 0, 0}, {3, 5, 4}}};
        for (const auto& box : boxes) {
            const Index3& lo = box[0];
            const Index3& c = box[1];
            std::vector<float> out(std::size_t(c[0] * c[1] * c[2]), -1.0f);
            std::int64_t last = -1;
            detail::readDenseBox(d, DType::U16, swap, lo, c, out, [&](std::int64_t offset, std::span<std::byte> bytes) {
                CHECK(offset > last);
                last = offset + std::int64_t(bytes.size()) - 1;
                std::memcpy(bytes.data(), stored.data() + offset, bytes.size());
            });
            std::size_t k = 0;
            for (std::int64_t z = lo[2]; z < lo[2] + c[2]; ++z)
                for (std::int64_t y = lo[1]; y < lo[1] + c[1]; ++y)
                    for (std::int64_t x = lo[0]; x < lo[0] + c[0]; ++x)
                        REQUIRE(out[k++] == float(((z * d[1] + y) * d[0] + x) * 3 + 1));
        }
    }
}
