// NRRD and NumPy .npy inputs: files written byte by byte here (and .npy files NumPy writes
// itself, when /usr/bin/python3 has numpy) open with the right info and read back every box;
// malformed files throw one-line InputErrors that name them.
#include <doctest/doctest.h>

#include <zlib.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "pipeline/error.hpp"
#include "storage/dtype.hpp"
#include "storage/volume.hpp"
#include "../scratch_dir.hpp"

namespace fs = std::filesystem;
using namespace vx::storage;

namespace {

fs::path scratch(const std::string& name)
{
    return vx::test::scratchDir(fs::path("storage_scratch") / "nrrd_npy" / name);
}

/// Integral values inside each integer type's range (so storing them is exact); fractions for floats.
std::vector<float> pattern(DType t, const Index3& d)
{
    std::vector<float> v(static_cast<std::size_t>(d[0] * d[1] * d[2]));
    for (std::size_t n = 0; n < v.size(); ++n) {
        const auto i = static_cast<std::int64_t>(n);
        switch (t) {
        case DType::U8:
            v[n] = static_cast<float>((i * 7 + 3) % 256);
            break;
        case DType::I8:
            v[n] = static_cast<float>((i * 7 + 3) % 256 - 128);
            break;
        case DType::U16:
            v[n] = static_cast<float>((i * 1009 + 17) % 65536);
            break;
        case DType::I16:
            v[n] = static_cast<float>((i * 1009 + 17) % 65536 - 32768);
            break;
        case DType::U32:
            v[n] = static_cast<float>(((i * 1000003) % 16777216) * 256); // exact in float, above 2^31
            break;
        case DType::I32:
            v[n] = static_cast<float>(((i * 1000003) % 16777216) * 256 - 2147483648LL);
            break;
        case DType::F32:
        case DType::F64:
            v[n] = static_cast<float>(i) * 0.37f - 11.5f;
            break;
        }
    }
    return v;
}

/// The stored bytes of values as dtype t, in either byte order (swapped here, independently
/// of storage/'s own helper).
std::string encode(DType t, const std::vector<float>& values, bool bigEndian)
{
    const std::size_t esize = dtypeSize(t);
    std::vector<std::byte> bytes(values.size() * esize);
    convertFromFloat(t, values, bytes);
    if (bigEndian) {
        for (std::size_t i = 0; i < bytes.size(); i += esize) {
            std::reverse(bytes.begin() + static_cast<std::ptrdiff_t>(i),
                         bytes.begin() + static_cast<std::ptrdiff_t>(i + esize));
        }
    }
    return std::string(reinterpret_cast<const char*>(bytes.data()), bytes.size());
}

std::string gzipped(const std::string& data, int level = 6)
{
    z_stream z{};
    REQUIRE(deflateInit2(&z, level, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY) == Z_OK); // 15 + 16: gzip wrapper
    std::string out(deflateBound(&z, static_cast<uLong>(data.size())), '\0');
    z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(data.data()));
    z.avail_in = static_cast<uInt>(data.size());
    z.next_out = reinterpret_cast<Bytef*>(out.data());
    z.avail_out = static_cast<uInt>(out.size());
    REQUIRE(deflate(&z, Z_FINISH) == Z_STREAM_END);
    out.resize(z.total_out);
    deflateEnd(&z);
    return out;
}

void writeFile(const fs::path& p, const std::string& bytes)
{
    std::ofstream out(p, std::ios::binary | std::ios::trunc);
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    REQUIRE(out.good());
}

std::string sizesText(const Index3& d)
{
    return std::to_string(d[0]) + " " + std::to_string(d[1]) + " " + std::to_string(d[2]);
}

/// A NRRD header through its blank line; extra lines are inserted before it.
std::string nrrdHeader(const std::string& type, const Index3& d, const std::string& encoding, const std::string& endian,
                       const std::string& extra = "")
{
    std::string h = "NRRD0004\n# written by test_nrrd_npy\ntype: " + type + "\ndimension: 3\nsizes: " + sizesText(d) +
                    "\nencoding: " + encoding + "\n";
    if (!endian.empty()) {
        h += "endian: " + endian + "\n";
    }
    return h + extra + "\n";
}

/// A .npy file: magic, version, header dict padded with spaces and '\n' to a multiple of 64.
std::string npyFile(int major, const std::string& dict, const std::string& payload)
{
    const std::size_t preamble = major == 1 ? 10 : 12;
    std::string header = dict;
    while ((preamble + header.size() + 1) % 64 != 0) {
        header += ' ';
    }
    header += '\n';
    std::string out = "\x93NUMPY";
    out += static_cast<char>(major);
    out += '\0';
    const std::size_t n = header.size();
    out += static_cast<char>(n & 0xff);
    out += static_cast<char>((n >> 8) & 0xff);
    if (major != 1) {
        out += static_cast<char>((n >> 16) & 0xff);
        out += static_cast<char>((n >> 24) & 0xff);
    }
    return out + header + payload;
}

std::string npyDict(const std::string& descr, const Index3& d, bool fortran = false)
{
    return "{'descr': '" + descr + "', 'fortran_order': " + (fortran ? "True" : "False") + ", 'shape': (" +
           std::to_string(d[2]) + ", " + std::to_string(d[1]) + ", " + std::to_string(d[0]) + "), }";
}

std::vector<float> expectedBox(const std::vector<float>& all, const Index3& d, const Index3& lo, const Index3& n)
{
    std::vector<float> out;
    for (std::int64_t z = lo[2]; z < lo[2] + n[2]; ++z) {
        for (std::int64_t y = lo[1]; y < lo[1] + n[1]; ++y) {
            for (std::int64_t x = lo[0]; x < lo[0] + n[0]; ++x) {
                out.push_back(all[static_cast<std::size_t>((z * d[1] + y) * d[0] + x)]);
            }
        }
    }
    return out;
}

std::vector<float> readBox(const VolumeSource& s, const Index3& lo, const Index3& n)
{
    std::vector<float> v(static_cast<std::size_t>(n[0] * n[1] * n[2]));
    s.read(lo, n, v);
    return v;
}

/// The whole volume, then boxes of every shape the read paths distinguish (whole slices,
/// whole rows of one slice, bricks, single rows and voxels), deliberately in decreasing z so
/// that sequential decoders must go back.
void checkBoxes(const VolumeSource& s, const std::vector<float>& all)
{
    const Index3 d = s.info().dims;
    struct Box {
        Index3 lo, n;
    };
    const std::vector<Box> boxes = {
        {{0, 0, 0}, d},
        {{d[0] - 1, d[1] - 1, d[2] - 1}, {1, 1, 1}},
        {{0, 0, d[2] / 2}, {d[0], d[1], d[2] - d[2] / 2}},
        {{0, 1, 2}, {d[0], d[1] - 2, 1}},
        {{0, 1, 1}, {d[0], d[1] - 1, d[2] - 2}},
        {{2, 1, 1}, {d[0] - 3, d[1] - 2, d[2] - 1}},
        {{1, 0, 0}, {d[0] - 1, d[1], 1}},
        {{3, 2, 0}, {2, 1, 1}},
        {{0, 0, 0}, {1, 1, 1}},
    };
    for (const Box& b : boxes) {
        CAPTURE(dimsText(b.lo));
        CAPTURE(dimsText(b.n));
        CHECK(readBox(s, b.lo, b.n) == expectedBox(all, d, b.lo, b.n));
    }
}

/// Checks that f() throws vx::InputError whose one-line message contains every one of parts.
template <class F> void checkInputError(F&& f, std::initializer_list<std::string> parts)
{
    bool thrown = false;
    try {
        f();
    } catch (const vx::InputError& e) {
        thrown = true;
        const std::string message = e.what();
        INFO("message: " << message);
        CHECK(message.find('\n') == std::string::npos);
        for (const std::string& p : parts) {
            CHECK_MESSAGE(message.find(p) != std::string::npos, "missing '" << p << "'");
        }
    }
    CHECK_MESSAGE(thrown, "no vx::InputError");
}

void checkOpenFails(const fs::path& p, std::initializer_list<std::string> parts)
{
    CAPTURE(p.string());
    checkInputError([&] { openVolume(p.string()); }, parts);
}

bool pythonHasNumpy()
{
    return std::system("/usr/bin/python3 -c 'import numpy' >/dev/null 2>&1") == 0;
}

const Index3 kDims{11, 7, 5};

} // namespace

TEST_CASE("Attached raw NRRD files open with their sizes, type, spacing and origin")
{
    //! Every type spelling the NRRD spec lists maps to our dtype; geometry comes from the header.
    const fs::path dir = scratch("nrrd_attached");
    struct Spelling {
        const char* text;
        DType type;
    };
    const Spelling spellings[] = {
        {"signed char", DType::I8},      {"int8", DType::I8},          {"int8_t", DType::I8},
        {"uchar", DType::U8},            {"unsigned char", DType::U8}, {"uint8", DType::U8},
        {"uint8_t", DType::U8},          {"short", DType::I16},        {"short int", DType::I16},
        {"signed short", DType::I16},    {"signed short int", DType::I16}, {"int16", DType::I16},
        {"int16_t", DType::I16},         {"ushort", DType::U16},       {"unsigned short", DType::U16},
        {"unsigned short int", DType::U16}, {"uint16", DType::U16},    {"uint16_t", DType::U16},
        {"int", DType::I32},             {"signed int", DType::I32},   {"int32", DType::I32},
        {"int32_t", DType::I32},         {"uint", DType::U32},         {"unsigned int", DType::U32},
        {"uint32", DType::U32},          {"uint32_t", DType::U32},     {"float", DType::F32},
        {"double", DType::F64},
    };
    for (const Spelling& s : spellings) {
        CAPTURE(s.text);
        const std::vector<float> values = pattern(s.type, kDims);
        const fs::path p = dir / "v.nrrd";
        writeFile(p, nrrdHeader(s.text, kDims, "raw", "little") + encode(s.type, values, false));
        const auto source = openVolume(p.string());
        CHECK(source->info().dims == kDims);
        CHECK(source->info().dtype == s.type);
        CHECK(source->info().name == p.string());
        CHECK(source->info().spacing == Vec3d{1.0, 1.0, 1.0});
        CHECK(source->info().origin == Vec3d{0.0, 0.0, 0.0});
        CHECK(source->info().filters.empty());
        checkBoxes(*source, values);
    }

    SUBCASE("spacings, comments, key/value pairs, CRLF lines and an upper-case extension")
    {
        const std::vector<float> values = pattern(DType::U8, kDims);
        const std::string header = "NRRD0005\r\ntype: uchar\r\ndimension: 3\r\n# a comment\r\nsizes: 11 7 5\r\n"
                                   "spacings: 0.5 2 nan\r\nspace origin: (1.5, -2,3e1)\r\nkinds: domain domain domain\r\n"
                                   "creator:=some tool: v1\r\nencoding: raw\r\n\r\n";
        const fs::path p = dir / "geometry.NRRD";
        writeFile(p, header + encode(DType::U8, values, false));
        const auto source = openVolume(p.string());
        CHECK(source->info().spacing == Vec3d{0.5, 2.0, 1.0}); // nan: unknown -> 1
        CHECK(source->info().origin == Vec3d{1.5, -2.0, 30.0});
        checkBoxes(*source, values);
    }
    SUBCASE("diagonal space directions give the spacing")
    {
        const std::vector<float> values = pattern(DType::F32, kDims);
        const fs::path p = dir / "directions.nrrd";
        writeFile(p, nrrdHeader("float", kDims, "raw", "little",
                                "space: left-posterior-superior\nspace directions: (0.25,0,0) (0, 0.5, 0) (0,0,4)\n"
                                "space origin: (10,20,30)\n") +
                         encode(DType::F32, values, false));
        const auto source = openVolume(p.string());
        CHECK(source->info().spacing == Vec3d{0.25, 0.5, 4.0});
        CHECK(source->info().origin == Vec3d{10.0, 20.0, 30.0});
        checkBoxes(*source, values);
    }
    SUBCASE("negative space directions read mirrored along those axes, over the same world box")
    {
        //! A flipped axis is stored from its far end: voxel 0 of the volume is the file's last
        //! along it, at origin + (n - 1) * direction, and the spacing is the direction's length.
        const std::vector<float> values = pattern(DType::F32, kDims);
        const fs::path p = dir / "flipped.nrrd";
        writeFile(p, nrrdHeader("float", kDims, "raw", "little",
                                "space dimension: 3\nspace directions: (-0.5,0,0) (0,2,0) (0,0,-4)\n"
                                "space origin: (10,20,30)\n") +
                         encode(DType::F32, values, false));
        const auto source = openVolume(p.string());
        CHECK(source->info().spacing == Vec3d{0.5, 2.0, 4.0});
        CHECK(source->info().origin == Vec3d{10.0 - 0.5 * double(kDims[0] - 1), 20.0, 30.0 - 4.0 * double(kDims[2] - 1)});
        std::vector<float> got(values.size());
        source->read({0, 0, 0}, kDims, got);
        std::size_t wrong = 0;
        for (std::int64_t z = 0; z < kDims[2]; ++z)
            for (std::int64_t y = 0; y < kDims[1]; ++y)
                for (std::int64_t x = 0; x < kDims[0]; ++x) {
                    const std::size_t file = std::size_t(((kDims[2] - 1 - z) * kDims[1] + y) * kDims[0] + (kDims[0] - 1 - x));
                    wrong += got[std::size_t((z * kDims[1] + y) * kDims[0] + x)] != values[file];
                }
        CHECK(wrong == 0);
    }
    SUBCASE("line skip and byte skip after an attached header, and byte skip -1")
    {
        const std::vector<float> values = pattern(DType::I16, kDims);
        const fs::path p = dir / "skips.nrrd";
        writeFile(p, nrrdHeader("short", kDims, "raw", "little", "line skip: 2\nbyte skip: 3\n") +
                         "junk line\nmore junk\nabc" + encode(DType::I16, values, false));
        checkBoxes(*openVolume(p.string()), values);
        const fs::path q = dir / "skip_end.nrrd";
        writeFile(q, nrrdHeader("short", kDims, "raw", "little", "byte skip: -1\n") + "whatever precedes the data" +
                         encode(DType::I16, values, false));
        checkBoxes(*openVolume(q.string()), values);
    }
}

TEST_CASE("Big-endian NRRD data reads back as the same values")
{
    //! Multi-byte types are byte-swapped on read; one-byte types ignore the endian field.
    const fs::path dir = scratch("nrrd_big_endian");
    for (DType t : {DType::I16, DType::U16, DType::I32, DType::U32, DType::F32, DType::F64}) {
        CAPTURE(dtypeName(t));
        const std::vector<float> values = pattern(t, kDims);
        const char* type = t == DType::I16   ? "short"
                           : t == DType::U16 ? "ushort"
                           : t == DType::I32 ? "int"
                           : t == DType::U32 ? "uint"
                           : t == DType::F32 ? "float"
                                             : "double";
        const fs::path p = dir / "v.nrrd";
        writeFile(p, nrrdHeader(type, kDims, "raw", "big") + encode(t, values, true));
        checkBoxes(*openVolume(p.string()), values);
    }
    const std::vector<float> bytes = pattern(DType::U8, kDims);
    writeFile(dir / "u8.nrrd", nrrdHeader("uchar", kDims, "raw", "big") + encode(DType::U8, bytes, false));
    checkBoxes(*openVolume((dir / "u8.nrrd").string()), bytes);
}

TEST_CASE("A detached .nhdr header reads its data file relative to the header's folder")
{
    //! "data file: name" resolves against the header, with line and byte skips in the data file.
    const fs::path dir = scratch("nrrd_detached");
    fs::create_directories(dir / "data");
    const std::vector<float> values = pattern(DType::U16, kDims);
    writeFile(dir / "data" / "v.raw", "header of another tool\n" + std::string(5, 'x') + encode(DType::U16, values, false));
    writeFile(dir / "v.nhdr", "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 11 7 5\nendian: little\nencoding: raw\n"
                              "spacings: 1 1 2.5\ndata file: data/v.raw\nline skip: 1\nbyte skip: 5\n");
    const auto source = openVolume((dir / "v.nhdr").string());
    CHECK(source->info().dims == kDims);
    CHECK(source->info().dtype == DType::U16);
    CHECK(source->info().spacing == Vec3d{1.0, 1.0, 2.5});
    CHECK(source->info().name == (dir / "v.nhdr").string());
    checkBoxes(*source, values);

    // An attached-style .nrrd may also name a data file ("datafile" is the old spelling).
    writeFile(dir / "data" / "plain.raw", encode(DType::U16, values, false));
    writeFile(dir / "named.nrrd", nrrdHeader("ushort", kDims, "raw", "little", "datafile: " +
                                                                                     (dir / "data" / "plain.raw").string() + "\n"));
    checkBoxes(*openVolume((dir / "named.nrrd").string()), values);
}

TEST_CASE("Gzip-encoded NRRD files read any box, in any order, from many threads")
{
    //! Sequential decoders restart for earlier offsets and run in parallel: results never depend on order.
    const fs::path dir = scratch("nrrd_gzip");
    const Index3 dims{37, 23, 19};
    const std::vector<float> values = pattern(DType::F32, dims);
    const fs::path attached = dir / "v.nrrd";
    writeFile(attached, nrrdHeader("float", dims, "gzip", "little") + gzipped(encode(DType::F32, values, false)));
    const auto source = openVolume(attached.string());
    CHECK(source->info().dims == dims);
    CHECK(source->info().filters == std::vector<std::string>{"gzip"});
    checkBoxes(*source, values);

    SUBCASE("big-endian shorts in a detached .raw.gz with a byte skip inside the compressed data")
    {
        const std::vector<float> shorts = pattern(DType::I16, dims);
        writeFile(dir / "s.raw.gz", gzipped(std::string(7, '\0') + encode(DType::I16, shorts, true), 1));
        writeFile(dir / "s.nhdr", "NRRD0004\ntype: short\ndimension: 3\nsizes: 37 23 19\nendian: big\nencoding: gz\n"
                                  "byte skip: 7\ndata file: s.raw.gz\n");
        checkBoxes(*openVolume((dir / "s.nhdr").string()), shorts);
    }
    SUBCASE("concurrent random boxes, whole-volume loads and value scans")
    {
        std::atomic<int> wrong{0};
        std::vector<std::thread> threads;
        for (int t = 0; t < 4; ++t) {
            threads.emplace_back([&, t] {
                std::mt19937 rng(static_cast<unsigned>(t) * 7919u + 1u);
                for (int i = 0; i < 25; ++i) {
                    Index3 lo{}, n{};
                    for (std::size_t a = 0; a < 3; ++a) {
                        lo[a] = std::uniform_int_distribution<std::int64_t>(0, dims[a] - 1)(rng);
                        n[a] = std::uniform_int_distribution<std::int64_t>(1, dims[a] - lo[a])(rng);
                    }
                    if (readBox(*source, lo, n) != expectedBox(values, dims, lo, n)) {
                        ++wrong;
                    }
                }
            });
        }
        for (std::thread& th : threads) {
            th.join();
        }
        CHECK(wrong == 0);
        CHECK(readBox(*source, {0, 0, 0}, dims) == expectedBox(values, dims, {0, 0, 0}, dims)); // the whole volume at once
        const auto [lo, hi] = valueRange(*source, 4096); // many small slabs in z order
        CHECK(lo == *std::min_element(values.begin(), values.end()));
        CHECK(hi == *std::max_element(values.begin(), values.end()));
    }
}

TEST_CASE(".npy files of each supported dtype open with shape (z, y, x) as dims (x, y, z)")
{
    //! Header versions 1-3, little- and big-endian descrs; data read through the memory map.
    const fs::path dir = scratch("npy");
    struct Case {
        const char* descr;
        DType type;
        bool big;
    };
    const Case cases[] = {
        {"|u1", DType::U8, false}, {"<u1", DType::U8, false},   {"|i1", DType::I8, false},
        {"<u2", DType::U16, false}, {">u2", DType::U16, true},  {"<i2", DType::I16, false},
        {">i2", DType::I16, true},  {"<u4", DType::U32, false}, {"<i4", DType::I32, false},
        {">i4", DType::I32, true},  {"<f4", DType::F32, false}, {">f4", DType::F32, true},
        {"<f8", DType::F64, false}, {">f8", DType::F64, true},
    };
    for (const Case& c : cases) {
        for (int major : {1, 2, 3}) {
            CAPTURE(c.descr);
            CAPTURE(major);
            const std::vector<float> values = pattern(c.type, kDims);
            const fs::path p = dir / "v.npy";
            writeFile(p, npyFile(major, npyDict(c.descr, kDims), encode(c.type, values, c.big)));
            const auto source = openVolume(p.string());
            CHECK(source->info().dims == kDims);
            CHECK(source->info().dtype == c.type);
            CHECK(source->info().name == p.string());
            CHECK(source->info().spacing == Vec3d{1.0, 1.0, 1.0});
            checkBoxes(*source, values);
        }
    }
    // Key order, quoting and spacing vary between writers; trailing bytes after the data are harmless.
    const std::vector<float> values = pattern(DType::F32, kDims);
    const fs::path p = dir / "odd_header.npy";
    writeFile(p, npyFile(1, "{\"shape\":(5,7,11),\"fortran_order\":False,\"descr\":\"<f4\"}",
                         encode(DType::F32, values, false) + "trailing"));
    checkBoxes(*openVolume(p.string()), values);
}

TEST_CASE("NumPy's own np.save output reads back as NumPy wrote it")
{
    //! Cross-check against the reference writer: u8, big-endian u16, f32, f64 and a version 2.0 header.
    if (!pythonHasNumpy()) {
        MESSAGE("skipped: /usr/bin/python3 has no numpy");
        return;
    }
    const fs::path dir = scratch("npy_numpy");
    const std::string script =
        "import numpy as np, sys\n"
        "d = sys.argv[1]\n"
        "a = np.arange(5 * 7 * 11, dtype=np.float64).reshape(5, 7, 11)\n"
        "np.save(d + '/u8.npy', (a % 256).astype(np.uint8))\n"
        "np.save(d + '/u16be.npy', (a * 97).astype('>u2'))\n"
        "np.save(d + '/f32.npy', (a * 0.1).astype(np.float32))\n"
        "np.save(d + '/f64.npy', a * 0.1)\n"
        "with open(d + '/v2.npy', 'wb') as f:\n"
        "    np.lib.format.write_array(f, (a - 100).astype(np.int16), version=(2, 0))\n"
        "np.save(d + '/fortran.npy', np.asfortranarray(a))\n"
        "np.save(d + '/flat.npy', a[0])\n";
    writeFile(dir / "make.py", script);
    REQUIRE(std::system(("/usr/bin/python3 '" + (dir / "make.py").string() + "' '" + dir.string() + "'").c_str()) == 0);

    const std::int64_t n = 5 * 7 * 11;
    const auto expect = [&](auto f) {
        std::vector<float> v(static_cast<std::size_t>(n));
        for (std::int64_t i = 0; i < n; ++i) {
            v[static_cast<std::size_t>(i)] = f(static_cast<double>(i));
        }
        return v;
    };
    const auto check = [&](const char* file, DType t, const std::vector<float>& values) {
        CAPTURE(file);
        const auto source = openVolume((dir / file).string());
        CHECK(source->info().dims == kDims);
        CHECK(source->info().dtype == t);
        checkBoxes(*source, values);
    };
    check("u8.npy", DType::U8, expect([](double i) { return static_cast<float>(std::fmod(i, 256.0)); }));
    check("u16be.npy", DType::U16, expect([](double i) { return static_cast<float>(i * 97); }));
    check("f32.npy", DType::F32, expect([](double i) { return static_cast<float>(i * 0.1); }));
    check("f64.npy", DType::F64, expect([](double i) { return static_cast<float>(i * 0.1); }));
    check("v2.npy", DType::I16, expect([](double i) { return static_cast<float>(i - 100); }));
    checkOpenFails(dir / "fortran.npy", {(dir / "fortran.npy").string(), "Fortran-order arrays are not supported",
                                         "np.ascontiguousarray"});
    checkOpenFails(dir / "flat.npy", {(dir / "flat.npy").string(), "2-D", "(7, 11)"});
}

TEST_CASE("Bad NRRD inputs throw an InputError that names the file")
{
    //! Magic, rank, encodings, types, geometry, sizes and payloads are all validated at open.
    const fs::path dir = scratch("nrrd_errors");
    const std::vector<float> values = pattern(DType::U16, kDims);
    const std::string payload = encode(DType::U16, values, false);
    const auto write = [&](const char* name, const std::string& bytes) {
        writeFile(dir / name, bytes);
        return dir / name;
    };
    const auto named = [&](const char* name) { return (dir / name).string(); };

    checkOpenFails(write("magic.nrrd", "NRRX0004\ntype: ushort\n\n"), {named("magic.nrrd"), "not a NRRD file"});
    checkOpenFails(write("empty.nrrd", ""), {named("empty.nrrd"), "not a NRRD file"});
    checkOpenFails(dir / "missing.nrrd", {named("missing.nrrd"), "no such file"});
    checkOpenFails(write("dim2.nrrd", "NRRD0004\ntype: ushort\ndimension: 2\nsizes: 11 7\nendian: little\n"
                                      "encoding: raw\n\n" + payload),
                   {named("dim2.nrrd"), "dimension 2"});
    checkOpenFails(write("ascii.nrrd", nrrdHeader("ushort", kDims, "ascii", "little") + "1 2 3\n"),
                   {named("ascii.nrrd"), "unsupported encoding 'ascii'"});
    checkOpenFails(write("bz2.nrrd", nrrdHeader("ushort", kDims, "bzip2", "little") + payload),
                   {named("bz2.nrrd"), "unsupported encoding 'bzip2'"});
    checkOpenFails(write("short.nrrd", nrrdHeader("ushort", kDims, "raw", "little") + payload.substr(10)),
                   {named("short.nrrd"), "truncated", std::to_string(payload.size())});
    checkOpenFails(write("long.nrrd", nrrdHeader("ushort", kDims, "raw", "little") + payload + "xx"),
                   {named("long.nrrd"), "expected " + std::to_string(payload.size())});
    checkOpenFails(write("noendian.nrrd", nrrdHeader("ushort", kDims, "raw", "") + payload),
                   {named("noendian.nrrd"), "endian"});
    checkOpenFails(write("int64.nrrd", nrrdHeader("long long", kDims, "raw", "little") + payload),
                   {named("int64.nrrd"), "64-bit"});
    checkOpenFails(write("block.nrrd", nrrdHeader("block", kDims, "raw", "little") + payload),
                   {named("block.nrrd"), "type 'block'"});
    checkOpenFails(write("oblique.nrrd", nrrdHeader("ushort", kDims, "raw", "little",
                                                    "space directions: (1,0.1,0) (0,1,0) (0,0,1)\n") +
                                             payload),
                   {named("oblique.nrrd"), "oblique space directions are not supported"});
    checkOpenFails(write("zero_spacing.nrrd", nrrdHeader("ushort", kDims, "raw", "little", "spacings: 1 0 1\n") + payload),
                   {named("zero_spacing.nrrd"), "spacing"});
    checkOpenFails(write("zero_size.nrrd", nrrdHeader("ushort", {11, 0, 5}, "raw", "little")),
                   {named("zero_size.nrrd"), ">= 1"});
    checkOpenFails(write("huge.nrrd", nrrdHeader("ushort", {1LL << 31, 1LL << 31, 1LL << 31}, "raw", "little")),
                   {named("huge.nrrd"), "too large"});
    checkOpenFails(write("nosizes.nrrd", "NRRD0004\ntype: ushort\ndimension: 3\nendian: little\nencoding: raw\n\n"),
                   {named("nosizes.nrrd"), "no 'sizes' field"});
    checkOpenFails(write("noblank.nrrd", "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 11 7 5\nendian: little\n"
                                         "encoding: raw\n"),
                   {named("noblank.nrrd"), "no blank line"});
    checkOpenFails(write("binary.nrrd", "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 11 7 5\nendian: little\n"
                                        "encoding: raw\n" + payload),
                   {named("binary.nrrd")});
    checkOpenFails(write("list.nhdr", "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 11 7 5\nendian: little\n"
                                      "encoding: raw\ndata file: LIST\na.raw\nb.raw\n"),
                   {named("list.nhdr"), "several data files"});
    checkOpenFails(write("pattern.nhdr", "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 11 7 5\nendian: little\n"
                                         "encoding: raw\ndata file: slice%03d.raw 1 5 1\n"),
                   {named("pattern.nhdr"), "several data files"});
    checkOpenFails(write("nodata.nhdr", "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 11 7 5\nendian: little\n"
                                        "encoding: raw\n"),
                   {named("nodata.nhdr"), "no 'data file' field"});
    checkOpenFails(write("lost.nhdr", "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 11 7 5\nendian: little\n"
                                      "encoding: raw\ndata file: lost.raw\n"),
                   {named("lost.raw"), "no such file"});
    write("data_short.raw", payload.substr(2));
    checkOpenFails(write("data_short.nhdr", "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 11 7 5\nendian: little\n"
                                            "encoding: raw\ndata file: data_short.raw\n"),
                   {named("data_short.raw"), "truncated", "data_short.nhdr"});
    checkOpenFails(write("gz_skip.nrrd", nrrdHeader("ushort", kDims, "gzip", "little", "byte skip: -1\n") +
                                             gzipped(payload)),
                   {named("gz_skip.nrrd"), "byte skip: -1"});

    SUBCASE("gzip payloads: not compressed, truncated, wrong length, corrupt")
    {
        const std::string gz = gzipped(payload);
        checkOpenFails(write("gz_plain.nrrd", nrrdHeader("ushort", kDims, "gzip", "little") + payload),
                       {named("gz_plain.nrrd"), "not gzip-compressed"});
        checkOpenFails(write("gz_cut.nrrd", nrrdHeader("ushort", kDims, "gzip", "little") + gz.substr(0, gz.size() / 2)),
                       {named("gz_cut.nrrd"), "gzip", "truncated"});
        checkOpenFails(write("gz_less.nrrd", nrrdHeader("ushort", kDims, "gzip", "little") + gzipped(payload.substr(4))),
                       {named("gz_less.nrrd"), "decompresses to " + std::to_string(payload.size() - 4)});

        // An invalid deflate block type right after the 10-byte gzip header: found on read.
        std::string badBlock = gz;
        badBlock[10] = '\x07';
        const auto bad = openVolume(write("gz_block.nrrd", nrrdHeader("ushort", kDims, "gzip", "little") + badBlock).string());
        checkInputError([&] { readBox(*bad, {0, 0, 0}, {1, 1, 1}); }, {named("gz_block.nrrd"), "corrupt gzip data"});

        // A changed byte in stored (level 0) blocks decodes fine but fails the CRC at the end.
        std::string stored = gzipped(payload, 0);
        stored[stored.size() / 2] = static_cast<char>(stored[stored.size() / 2] ^ 0x55);
        const auto crc = openVolume(write("gz_crc.nrrd", nrrdHeader("ushort", kDims, "gzip", "little") + stored).string());
        checkInputError([&] { readBox(*crc, {0, 0, 0}, kDims); }, {named("gz_crc.nrrd"), "corrupt gzip data"});
    }
}

TEST_CASE("Bad .npy inputs throw an InputError that names the file")
{
    //! Magic, version, header syntax, dtype, order, rank and payload size are validated at open.
    const fs::path dir = scratch("npy_errors");
    const std::vector<float> values = pattern(DType::U16, kDims);
    const std::string payload = encode(DType::U16, values, false);
    const auto write = [&](const char* name, const std::string& bytes) {
        writeFile(dir / name, bytes);
        return dir / name;
    };
    const auto named = [&](const char* name) { return (dir / name).string(); };

    std::string wrongMagic = npyFile(1, npyDict("<u2", kDims), payload);
    wrongMagic[1] = 'M';
    checkOpenFails(write("magic.npy", wrongMagic), {named("magic.npy"), "not a NumPy .npy file"});
    checkOpenFails(write("tiny.npy", "\x93NUM"), {named("tiny.npy"), "not a NumPy .npy file"});
    checkOpenFails(dir / "missing.npy", {named("missing.npy"), "no such file"});
    std::string v4 = npyFile(1, npyDict("<u2", kDims), payload);
    v4[6] = 4;
    checkOpenFails(write("v4.npy", v4), {named("v4.npy"), "version 4.0"});
    checkOpenFails(write("fortran.npy", npyFile(1, npyDict("<u2", kDims, true), payload)),
                   {named("fortran.npy"), "Fortran-order arrays are not supported; use np.ascontiguousarray"});
    checkOpenFails(write("flat.npy", npyFile(1, "{'descr': '<u2', 'fortran_order': False, 'shape': (77, 5), }", payload)),
                   {named("flat.npy"), "2-D", "need a 3-D array"});
    checkOpenFails(write("line.npy", npyFile(1, "{'descr': '<u2', 'fortran_order': False, 'shape': (385,), }", payload)),
                   {named("line.npy"), "1-D", "(385,)"});
    checkOpenFails(write("i8.npy", npyFile(1, npyDict("<i8", kDims), payload + payload + payload + payload)),
                   {named("i8.npy"), "dtype '<i8' is not supported"});
    checkOpenFails(write("c8.npy", npyFile(1, npyDict("<c8", kDims), payload)), {named("c8.npy"), "dtype '<c8'"});
    checkOpenFails(write("bool.npy", npyFile(1, npyDict("|b1", kDims), payload)), {named("bool.npy"), "dtype '|b1'"});
    checkOpenFails(write("record.npy",
                         npyFile(1, "{'descr': [('a', '<u2')], 'fortran_order': False, 'shape': (5, 7, 11), }", payload)),
                   {named("record.npy"), "structured dtypes are not supported"});
    checkOpenFails(write("short.npy", npyFile(1, npyDict("<u2", kDims), payload.substr(1))),
                   {named("short.npy"), "truncated", std::to_string(payload.size())});
    checkOpenFails(write("header_cut.npy", npyFile(1, npyDict("<u2", kDims), "").substr(0, 40)),
                   {named("header_cut.npy"), "truncated .npy header"});
    checkOpenFails(write("syntax.npy", npyFile(1, "{'descr': '<u2', 'fortran_order': False, 'shape': (5, 7, 11}", payload)),
                   {named("syntax.npy"), "malformed .npy header"});
    checkOpenFails(write("nokey.npy", npyFile(1, "{'descr': '<u2', 'shape': (5, 7, 11), }", payload)),
                   {named("nokey.npy"), "malformed .npy header"});
    checkOpenFails(write("zero.npy", npyFile(1, npyDict("<u2", {11, 0, 5}), "")), {named("zero.npy"), ">= 1"});
}

TEST_CASE("NRRD and .npy files take no dims or dtype options and cannot be written")
{
    //! They describe themselves; writing under their names would produce a raw file that does not read back.
    const fs::path dir = scratch("nrrd_npy_options");
    const std::vector<float> values = pattern(DType::U8, kDims);
    writeFile(dir / "v.nrrd", nrrdHeader("uchar", kDims, "raw", "") + encode(DType::U8, values, false));
    writeFile(dir / "v.npy", npyFile(1, npyDict("|u1", kDims), encode(DType::U8, values, false)));
    OpenOptions options;
    options.dims = kDims;
    for (const char* name : {"v.nrrd", "v.npy"}) {
        const std::string spec = (dir / name).string();
        checkInputError([&] { openVolume(spec, options); }, {spec, "raw files only"});
        VolumeInfo info;
        info.dims = kDims;
        info.dtype = DType::U8;
        checkInputError([&] { createVolume(spec, info); }, {spec, "not supported"});
    }
}
