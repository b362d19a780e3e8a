// Volume input/output: HDF5 and raw round trips, sub-box reads, attributes, value ranges,
// and the one-line InputErrors users see for bad input.
#include <doctest/doctest.h>

#include <hdf5.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <vector>

#include <tbb/parallel_for.h>

#include "pipeline/error.hpp"
#include "storage/dtype.hpp"
#include "storage/volume.hpp"
#include "../scratch_dir.hpp"

namespace fs = std::filesystem;
using namespace vx::storage;

namespace {

/// A fresh, empty scratch folder for one test.
fs::path scratch(const std::string& name)
{
    return vx::test::scratchDir(fs::path("storage_scratch") / name);
}

/// A value pattern that fills each dtype's range without repeating too soon.
float pattern(DType t, std::int64_t i, std::int64_t j, std::int64_t k)
{
    switch (t) {
    case DType::U8:
        return static_cast<float>((i + 3 * j + 7 * k) % 256);
    case DType::U16:
        return static_cast<float>((i * 13 + j * 101 + k * 1009) % 65536);
    default:
        return static_cast<float>(std::sin(0.1 * i) + 0.01 * j - 0.5 * k + 0.125);
    }
}

std::vector<float> patternVolume(DType t, const Index3& d)
{
    std::vector<float> v(static_cast<std::size_t>(d[0] * d[1] * d[2]));
    for (std::int64_t k = 0; k < d[2]; ++k) {
        for (std::int64_t j = 0; j < d[1]; ++j) {
            for (std::int64_t i = 0; i < d[0]; ++i) {
                v[static_cast<std::size_t>((k * d[1] + j) * d[0] + i)] = pattern(t, i, j, k);
            }
        }
    }
    return v;
}

/// Writes values in uneven slabs, out of order: [z1, nz), [0, 1), [1, z1).
void writeInPieces(const std::string& spec, const VolumeInfo& info, const std::vector<float>& values)
{
    auto writer = createVolume(spec, info);
    const std::int64_t slice = info.dims[0] * info.dims[1];
    const std::int64_t nz = info.dims[2];
    const std::int64_t z1 = std::max<std::int64_t>(1, nz / 3);
    const auto write = [&](std::int64_t z0, std::int64_t n) {
        writer->writeSlab(z0, n,
                          std::span<const float>(values.data() + z0 * slice, static_cast<std::size_t>(n * slice)));
    };
    write(z1, nz - z1);
    write(0, 1);
    write(1, z1 - 1);
    writer->commit();
}

std::vector<float> readAll(const VolumeSource& source)
{
    const Index3& d = source.info().dims;
    std::vector<float> v(static_cast<std::size_t>(d[0] * d[1] * d[2]));
    source.read({0, 0, 0}, d, v);
    return v;
}

/// Checks that f() throws vx::InputError whose message contains every one of parts.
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

// ---- foreign HDF5 files, written with the C API as other tools would ----

struct H5File {
    hid_t id;
    explicit H5File(const fs::path& p) : id(H5Fcreate(p.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT))
    {
        REQUIRE(id >= 0);
    }
    ~H5File() { H5Fclose(id); }
};

void writeNumeric(hid_t file, const char* name, hid_t fileType, hid_t memType, const std::vector<hsize_t>& dims,
                  const void* data, hid_t dcpl = H5P_DEFAULT)
{
    const hid_t space = H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr);
    const hid_t dset = H5Dcreate2(file, name, fileType, space, H5P_DEFAULT, dcpl, H5P_DEFAULT);
    REQUIRE(dset >= 0);
    REQUIRE(H5Dwrite(dset, memType, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) >= 0);
    H5Dclose(dset);
    H5Sclose(space);
}

void writeDoubleAttribute(hid_t file, const char* dataset, const char* name, std::vector<double> values)
{
    const hid_t dset = H5Dopen2(file, dataset, H5P_DEFAULT);
    const hsize_t n = values.size();
    const hid_t space = H5Screate_simple(1, &n, nullptr);
    const hid_t attr = H5Acreate2(dset, name, H5T_IEEE_F64LE, space, H5P_DEFAULT, H5P_DEFAULT);
    REQUIRE(H5Awrite(attr, H5T_NATIVE_DOUBLE, values.data()) >= 0);
    H5Aclose(attr);
    H5Sclose(space);
    H5Dclose(dset);
}

void writeText(const fs::path& p, const std::string& text)
{
    std::ofstream out(p, std::ios::binary);
    out << text;
}

std::string specOf(const fs::path& file, const char* dataset)
{
    return file.string() + ":" + dataset;
}

} // namespace

TEST_CASE("HDF5 volumes round-trip u8, u16 and f32 values written in several slabs")
{
    //! Dims that are not multiples of the 64^3 chunk, slabs out of order: every voxel reads back.
    const fs::path dir = scratch("h5_roundtrip");
    const Index3 dims{100, 37, 25};
    for (DType t : {DType::U8, DType::U16, DType::F32}) {
        CAPTURE(dtypeName(t));
        const std::string spec = specOf(dir / (std::string(dtypeName(t)) + ".h5"), "/group/density");
        VolumeInfo info;
        info.dims = dims;
        info.dtype = t;
        const std::vector<float> values = patternVolume(t, dims);
        writeInPieces(spec, info, values);

        const auto source = openVolume(spec);
        CHECK(source->info().dims == dims);
        CHECK(source->info().dtype == t);
        CHECK(source->info().name == spec);
        REQUIRE(source->info().chunk.has_value());
        CHECK(*source->info().chunk == Index3{64, 37, 25});
        CHECK(source->info().filters.empty());
        CHECK_FALSE(source->info().valueRange.has_value());
        CHECK(readAll(*source) == values);
    }
}

TEST_CASE("Raw volumes round-trip u8, u16 and f32 values written in several slabs")
{
    //! Same as HDF5: the raw file plus its sidecar describe the volume completely.
    const fs::path dir = scratch("raw_roundtrip");
    const Index3 dims{100, 37, 25};
    for (DType t : {DType::U8, DType::U16, DType::F32}) {
        CAPTURE(dtypeName(t));
        const fs::path raw = dir / (std::string(dtypeName(t)) + ".raw");
        VolumeInfo info;
        info.dims = dims;
        info.dtype = t;
        const std::vector<float> values = patternVolume(t, dims);
        writeInPieces(raw.string(), info, values);

        CHECK(fs::file_size(raw) == static_cast<std::uintmax_t>(100 * 37 * 25) * dtypeSize(t));
        CHECK(fs::exists(raw.string() + ".json"));
        for (const std::string& spec : {raw.string(), raw.string() + ".json"}) {
            const auto source = openVolume(spec);
            CHECK(source->info().dims == dims);
            CHECK(source->info().dtype == t);
            CHECK_FALSE(source->info().chunk.has_value());
            CHECK(readAll(*source) == values);
        }
    }
}

TEST_CASE("Reading a sub-box returns the matching region of the whole volume")
{
    //! Hyperslab (HDF5) and row-wise pread (raw) paths agree with indexing the whole volume.
    const fs::path dir = scratch("subbox");
    const Index3 d{100, 37, 25};
    VolumeInfo info;
    info.dims = d;
    info.dtype = DType::U16;
    const std::vector<float> values = patternVolume(info.dtype, d);
    writeInPieces(specOf(dir / "v.h5", "/v"), info, values);
    writeInPieces((dir / "v.raw").string(), info, values);
    info.dtype = DType::F32;
    const std::vector<float> floats = patternVolume(info.dtype, d);
    writeInPieces((dir / "f.raw").string(), info, floats);

    struct Box {
        Index3 lo, count;
    };
    const Box boxes[] = {
        {{13, 5, 3}, {70, 20, 17}}, // interior, crosses the x chunk boundary at 64
        {{50, 3, 1}, {2, 30, 2}},   // narrow: raw reads row by row instead of spanning rows
        {{0, 0, 0}, {1, 1, 1}},     // one voxel
        {{99, 36, 24}, {1, 1, 1}},  // the last voxel
        {{0, 2, 4}, {100, 30, 5}},  // whole rows: raw reads runs of rows
        {{0, 0, 7}, {100, 37, 2}},  // whole slices
        {{50, 10, 0}, {0, 5, 5}},   // empty
    };
    for (const std::string& spec : {specOf(dir / "v.h5", "/v"), (dir / "v.raw").string(), (dir / "f.raw").string()}) {
        const auto source = openVolume(spec);
        const std::vector<float>& whole = spec.find("f.raw") != std::string::npos ? floats : values;
        for (const Box& b : boxes) {
            CAPTURE(spec);
            CAPTURE(b.lo[0]);
            CAPTURE(b.lo[1]);
            CAPTURE(b.lo[2]);
            std::vector<float> got(static_cast<std::size_t>(b.count[0] * b.count[1] * b.count[2]));
            source->read(b.lo, b.count, got);
            std::vector<float> expected;
            for (std::int64_t k = b.lo[2]; k < b.lo[2] + b.count[2]; ++k) {
                for (std::int64_t j = b.lo[1]; j < b.lo[1] + b.count[1]; ++j) {
                    for (std::int64_t i = b.lo[0]; i < b.lo[0] + b.count[0]; ++i) {
                        expected.push_back(whole[static_cast<std::size_t>((k * d[1] + j) * d[0] + i)]);
                    }
                }
            }
            CHECK(got == expected);
        }
        // A box outside the volume is a caller bug: an invariant check, not silent garbage.
        std::vector<float> one(1);
        CHECK_THROWS_AS(source->read({100, 0, 0}, {1, 1, 1}, one), vx::Error);
    }
}

TEST_CASE("Many threads reading one HDF5 volume at once get the same data as one thread")
{
    //! read() is thread-safe: HDF5 calls are serialized inside, each read has its own selection.
    const fs::path dir = scratch("threads");
    const Index3 d{70, 66, 65};
    VolumeInfo info;
    info.dims = d;
    info.dtype = DType::F32;
    const std::vector<float> values = patternVolume(info.dtype, d);
    writeInPieces(specOf(dir / "v.h5", "/v"), info, values);
    writeInPieces((dir / "v.raw").string(), info, values);
    for (const std::string& spec : {specOf(dir / "v.h5", "/v"), (dir / "v.raw").string()}) {
        const auto source = openVolume(spec);
        std::vector<int> ok(64, 0);
        tbb::parallel_for(0, 64, [&](int n) {
            const Index3 lo{n % 6, (n / 6) % 2, n % 3};
            const Index3 count{d[0] - lo[0], 65 - lo[1], 63};
            std::vector<float> got(static_cast<std::size_t>(count[0] * count[1] * count[2]));
            source->read(lo, count, got);
            bool same = true;
            for (std::int64_t k = 0; k < count[2] && same; ++k) {
                for (std::int64_t j = 0; j < count[1] && same; ++j) {
                    for (std::int64_t i = 0; i < count[0]; ++i) {
                        const float want =
                            values[static_cast<std::size_t>(((k + lo[2]) * d[1] + j + lo[1]) * d[0] + i + lo[0])];
                        if (got[static_cast<std::size_t>((k * count[1] + j) * count[0] + i)] != want) {
                            same = false;
                            break;
                        }
                    }
                }
            }
            ok[static_cast<std::size_t>(n)] = same ? 1 : 0;
        });
        CAPTURE(spec);
        CHECK(std::count(ok.begin(), ok.end(), 1) == 64);
    }
}

TEST_CASE("Spacing, origin and value range round-trip through HDF5 attributes and the raw sidecar")
{
    //! The geometry a writer is given is the geometry a reader sees.
    const fs::path dir = scratch("attributes");
    VolumeInfo info;
    info.dims = {5, 4, 3};
    info.dtype = DType::U8;
    info.spacing = {0.5, 2.0, 1.25};
    info.origin = {-1.0, 10.0, 3.5};
    info.valueRange = std::pair{2.0, 200.0};
    const std::vector<float> values = patternVolume(info.dtype, info.dims);
    for (const std::string& spec : {specOf(dir / "a.h5", "/a"), (dir / "a.raw").string()}) {
        CAPTURE(spec);
        writeInPieces(spec, info, values);
        const auto source = openVolume(spec);
        CHECK(source->info().spacing == info.spacing);
        CHECK(source->info().origin == info.origin);
        REQUIRE(source->info().valueRange.has_value());
        CHECK(*source->info().valueRange == *info.valueRange);
        // A stored range is trusted: valueRange() returns it without scanning.
        CHECK(valueRange(*source) == *info.valueRange);
    }
    // setValueRange() replaces the range given at creation.
    {
        auto writer = createVolume((dir / "b.raw").string(), info);
        writer->writeSlab(0, 3, values);
        writer->setValueRange({7.0, 9.0});
        writer->commit();
        CHECK(*openVolume((dir / "b.raw").string())->info().valueRange == std::pair{7.0, 9.0});
        auto other = createVolume((dir / "c.raw").string(), info);
        checkInputError([&] { other->setValueRange({9.0, 7.0}); }, {"c.raw", "value_range"});
    }
}

TEST_CASE("Writers round integers to nearest, saturate to the type's range and store NaN as 0")
{
    //! Conversion float -> dtype is the same for HDF5 and raw targets.
    const fs::path dir = scratch("convert");
    const float nan = std::numeric_limits<float>::quiet_NaN();
    const std::vector<float> in{-5.0f, 0.4f, 0.5f, 1.5f, 254.6f, 300.0f, nan, 70000.0f};
    const std::vector<float> u8{0, 0, 1, 2, 255, 255, 0, 255};
    const std::vector<float> u16{0, 0, 1, 2, 255, 300, 0, 65535};
    for (const char* ext : {".h5", ".raw"}) {
        for (DType t : {DType::U8, DType::U16}) {
            CAPTURE(ext);
            CAPTURE(dtypeName(t));
            const fs::path file = dir / (std::string(dtypeName(t)) + ext);
            const std::string spec = std::string(ext) == ".h5" ? specOf(file, "/v") : file.string();
            VolumeInfo info;
            info.dims = {8, 1, 1};
            info.dtype = t;
            auto writer = createVolume(spec, info);
            writer->writeSlab(0, 1, in);
            writer->commit();
            CHECK(readAll(*openVolume(spec)) == (t == DType::U8 ? u8 : u16));
        }
    }
    CHECK(quantize(DType::U8, 254.6) == 255.0);
    CHECK(quantize(DType::I8, -200.0) == -128.0);
    CHECK(quantize(DType::F32, 0.1) == static_cast<double>(0.1f));
}

TEST_CASE("An uncommitted writer leaves nothing behind and a committed one replaces the old file")
{
    //! Output appears only at commit(): temporaries are removed, existing targets replaced.
    const fs::path dir = scratch("atomic");
    VolumeInfo info;
    info.dims = {4, 4, 4};
    info.dtype = DType::F32;
    std::vector<float> values(64, 1.0f);
    for (const std::string& spec : {specOf(dir / "a.h5", "/v"), (dir / "a.raw").string()}) {
        CAPTURE(spec);
        {
            auto writer = createVolume(spec, info);
            writer->writeSlab(0, 4, values);
        } // destroyed without commit
        CHECK(fs::is_empty(dir));

        writeInPieces(spec, info, values);
        std::fill(values.begin(), values.end(), 2.0f);
        writeInPieces(spec, info, values);
        CHECK(readAll(*openVolume(spec)) == values);
        std::fill(values.begin(), values.end(), 1.0f);

        // Committing before every slice is written is an error, and leaves no temporary.
        {
            auto writer = createVolume(spec, info);
            writer->writeSlab(0, 2, std::span<const float>(values.data(), 32));
            CHECK_THROWS_AS(writer->commit(), vx::Error);
        }
        for (const auto& entry : fs::directory_iterator(dir)) {
            CHECK(entry.path().filename().string().find(".tmp-") == std::string::npos);
        }
        fs::remove_all(dir);
        fs::create_directories(dir);
    }
}

TEST_CASE("HDF5 inputs report the chunking and filters of datasets other tools wrote")
{
    //! Foreign files: deflate + shuffle, contiguous layout, big-endian integers and f64.
    const fs::path dir = scratch("foreign");
    const fs::path file = dir / "foreign.h5";
    std::vector<std::int16_t> data(6 * 5 * 4);
    for (std::size_t i = 0; i < data.size(); ++i) {
        data[i] = static_cast<std::int16_t>(static_cast<int>(i) * 7 - 300);
    }
    {
        H5File f(file);
        const hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
        const hsize_t chunk[3] = {2, 3, 4}; // (z, y, x)
        H5Pset_chunk(dcpl, 3, chunk);
        H5Pset_shuffle(dcpl);
        H5Pset_deflate(dcpl, 4);
        writeNumeric(f.id, "/packed", H5T_STD_I16BE, H5T_NATIVE_INT16, {4, 5, 6}, data.data(), dcpl);
        H5Pclose(dcpl);
        std::vector<double> doubles(data.begin(), data.end());
        writeNumeric(f.id, "/plain", H5T_IEEE_F64BE, H5T_NATIVE_DOUBLE, {4, 5, 6}, doubles.data());
    }
    const std::vector<float> expected(data.begin(), data.end());

    const auto packed = openVolume(specOf(file, "/packed"));
    CHECK(packed->info().dims == Index3{6, 5, 4});
    CHECK(packed->info().dtype == DType::I16);
    REQUIRE(packed->info().chunk.has_value());
    CHECK(*packed->info().chunk == Index3{4, 3, 2});
    CHECK(packed->info().filters == std::vector<std::string>{"shuffle", "deflate(4)"});
    // big-endian chunks through voxstream's own (bounded) decoder, swapped after it
    CHECK(packed->info().readPath.rfind("chunks decoded by voxstream", 0) == 0);
    CHECK(readAll(*packed) == expected);

    const auto plain = openVolume(specOf(file, "/plain"));
    CHECK(plain->info().dtype == DType::F64);
    CHECK_FALSE(plain->info().chunk.has_value());
    CHECK(plain->info().filters.empty());
    CHECK(readAll(*plain) == expected);
    CHECK(valueRange(*plain) == std::pair{-300.0, 119.0 * 7 - 300.0});
}

TEST_CASE("A 4-D dataset reads the time step OpenOptions names, chunked across steps or not, and refuses without one")
{
    //! (t, z, y, x): chunks of one step and of two (deflate; the second step of a chunk is
    //! read from its middle), contiguous, and the refusals that name the steps.
    const fs::path dir = scratch("four_d");
    const fs::path file = dir / "t.h5";
    const std::vector<hsize_t> dims{3, 4, 5, 6}; // t, z, y, x
    std::vector<std::int16_t> data(3 * 4 * 5 * 6);
    for (std::size_t i = 0; i < data.size(); ++i) data[i] = static_cast<std::int16_t>(int(i) * 3 - 200);
    {
        H5File f(file);
        for (const auto& [name, chunk] : {std::pair{"/one", std::array<hsize_t, 4>{1, 2, 5, 4}},
                                          std::pair{"/two", std::array<hsize_t, 4>{2, 3, 2, 6}}}) {
            const hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
            H5Pset_chunk(dcpl, 4, chunk.data());
            H5Pset_deflate(dcpl, 3);
            writeNumeric(f.id, name, H5T_STD_I16LE, H5T_NATIVE_INT16, dims, data.data(), dcpl);
            H5Pclose(dcpl);
        }
        writeNumeric(f.id, "/plain", H5T_STD_I16LE, H5T_NATIVE_INT16, dims, data.data());
    }
    for (const char* name : {"/one", "/two", "/plain"}) {
        CAPTURE(name);
        for (std::int64_t t = 0; t < 3; ++t) {
            OpenOptions o;
            o.timeStep = t;
            const auto v = openVolume(specOf(file, name), o);
            CHECK(v->info().dims == Index3{6, 5, 4});
            if (std::string(name) != "/plain") CHECK(v->info().readPath.rfind("chunks decoded by voxstream", 0) == 0);
            const std::vector<float> expected(data.begin() + t * 120, data.begin() + (t + 1) * 120);
            CHECK(readAll(*v) == expected);
        }
    }
    CHECK_THROWS_WITH_AS(openVolume(specOf(file, "/two")), doctest::Contains("3 time steps"), vx::InputError);
    OpenOptions past;
    past.timeStep = 3;
    CHECK_THROWS_WITH_AS(openVolume(specOf(file, "/two"), past), doctest::Contains("--time 3"), vx::InputError);
}

TEST_CASE("Raw volumes open through a sidecar beside them, the sidecar itself, or dims and dtype options")
{
    //! "vol.raw" finds "vol.raw.json" or "vol.json"; options describe or override a raw file.
    const fs::path dir = scratch("raw_open");
    const Index3 d{3, 2, 2};
    std::vector<std::uint16_t> data(12);
    for (std::size_t i = 0; i < data.size(); ++i) {
        data[i] = static_cast<std::uint16_t>(1000 * i);
    }
    {
        std::ofstream out(dir / "vol.raw", std::ios::binary);
        out.write(reinterpret_cast<const char*>(data.data()), static_cast<std::streamsize>(data.size() * 2));
    }
    std::vector<float> expected(data.begin(), data.end());

    OpenOptions options;
    options.dims = d;
    options.dtype = DType::U16;
    CHECK(readAll(*openVolume((dir / "vol.raw").string(), options)) == expected);

    writeText(dir / "vol.json", R"({"format": "voxstream-raw", "version": 1, "file": "vol.raw",
                                    "dims": [3, 2, 2], "dtype": "u16", "byte_order": "little",
                                    "spacing": [1, 2, 3], "origin": [0, 0, 0]})");
    const auto viaStem = openVolume((dir / "vol.raw").string());
    CHECK(viaStem->info().spacing == Vec3d{1, 2, 3});
    CHECK(readAll(*viaStem) == expected);
    CHECK(readAll(*openVolume((dir / "vol.json").string())) == expected);

    // Options override the sidecar: the same 24 bytes as 6 x 2 x 1 u16, or 3 x 2 x 1 i32.
    OpenOptions reshape;
    reshape.dims = Index3{6, 2, 1};
    CHECK(openVolume((dir / "vol.raw").string(), reshape)->info().dims == Index3{6, 2, 1});
    OpenOptions retype;
    retype.dims = Index3{3, 2, 1};
    retype.dtype = DType::I32;
    CHECK(openVolume((dir / "vol.json").string(), retype)->info().dtype == DType::I32);
}

TEST_CASE("valueRange ignores NaN and infinities and scans in bounded slabs")
{
    //! The scanned range covers finite values only, whatever the slab size.
    const fs::path dir = scratch("value_range");
    const Index3 d{33, 17, 9};
    std::vector<float> values = patternVolume(DType::F32, d);
    values[5] = std::numeric_limits<float>::quiet_NaN();
    values[77] = std::numeric_limits<float>::infinity();
    values[1000] = -std::numeric_limits<float>::infinity();
    values[2000] = 50.0f;
    values[3000] = -60.0f;
    VolumeInfo info;
    info.dims = d;
    info.dtype = DType::F32;
    for (const std::string& spec : {specOf(dir / "v.h5", "/v"), (dir / "v.raw").string()}) {
        CAPTURE(spec);
        writeInPieces(spec, info, values);
        const auto source = openVolume(spec);
        // 64 MiB (one slab), 5 slices, 3 rows, 10 voxels of a row.
        for (std::size_t bytes :
             {std::size_t(64) << 20, std::size_t(33 * 17 * 5 * 4), std::size_t(33 * 3 * 4), std::size_t(40)}) {
            CAPTURE(bytes);
            CHECK(valueRange(*source, bytes) == std::pair{-60.0, 50.0});
        }
    }
    std::vector<float> allNan(27, std::numeric_limits<float>::quiet_NaN());
    info.dims = {3, 3, 3};
    writeInPieces((dir / "nan.raw").string(), info, allNan);
    CHECK(valueRange(*openVolume((dir / "nan.raw").string())) == std::pair{0.0, 0.0});
}

TEST_CASE("Bad HDF5 inputs throw an InputError that names the input")
{
    //! Missing file, missing dataset, wrong rank, non-numeric and unsupported types, bad spacing.
    const fs::path dir = scratch("h5_errors");
    const fs::path file = dir / "vol.h5";
    {
        H5File f(file);
        const std::vector<float> img(12, 1.0f);
        writeNumeric(f.id, "/img", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, {3, 4}, img.data());
        const std::vector<float> vol(8, 1.0f);
        writeNumeric(f.id, "/vol", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, {2, 2, 2}, vol.data());
        writeNumeric(f.id, "/flat", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, {2, 2, 2}, vol.data());
        writeDoubleAttribute(f.id, "/flat", "spacing", {1.0, 0.0, 1.0});
        writeNumeric(f.id, "/short", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, {2, 2, 2}, vol.data());
        writeDoubleAttribute(f.id, "/short", "origin", {1.0, 2.0});
        const std::vector<std::int64_t> wide(8, 1);
        writeNumeric(f.id, "/wide", H5T_STD_I64LE, H5T_NATIVE_INT64, {2, 2, 2}, wide.data());

        const hid_t str = H5Tcopy(H5T_C_S1);
        H5Tset_size(str, 8);
        const char names[2][8] = {"alpha", "beta"};
        writeNumeric(f.id, "/names", str, str, {2}, names);
        H5Tclose(str);
        H5Gclose(H5Gcreate2(f.id, "/group", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
    }
    const std::string h5 = file.string();
    checkInputError([&] { openVolume((dir / "nope.h5").string() + ":/density"); }, {"nope.h5", "no such file"});
    checkInputError([&] { openVolume(h5 + ":/density"); }, {h5 + ":/density", "no such dataset"});
    checkInputError([&] { openVolume(h5 + ":/a/b/c"); }, {h5 + ":/a/b/c", "no such dataset"});
    checkInputError([&] { openVolume(h5 + ":/group"); }, {h5 + ":/group", "not a dataset"});
    checkInputError([&] { openVolume(h5 + ":/img"); }, {h5 + ":/img", "dataset is 2-D, need 3-D"});
    checkInputError([&] { openVolume(h5 + ":/names"); }, {h5 + ":/names", "not numeric (string)"});
    checkInputError([&] { openVolume(h5 + ":/wide"); }, {h5 + ":/wide", "i64"});
    checkInputError([&] { openVolume(h5 + ":/flat"); }, {h5 + ":/flat", "spacing"});
    checkInputError([&] { openVolume(h5 + ":/short"); }, {h5 + ":/short", "origin", "need 3"});
    checkInputError([&] { openVolume(h5); }, {h5, ":/vol"}); // forgot the dataset: suggest one

    writeText(dir / "text.h5", "not HDF5 at all");
    checkInputError([&] { openVolume((dir / "text.h5").string() + ":/x"); }, {"text.h5", "not an HDF5 file"});
    CHECK_NOTHROW(openVolume(h5 + ":/vol"));
}

TEST_CASE("Bad raw inputs throw an InputError that names the input")
{
    //! Wrong size, malformed or incomplete sidecar, bad spacing, no description at all.
    const fs::path dir = scratch("raw_errors");
    writeText(dir / "vol.raw", std::string(123, '\0'));
    const std::string raw = (dir / "vol.raw").string();
    OpenOptions options;
    options.dims = Index3{64, 64, 64};
    options.dtype = DType::F32;
    checkInputError([&] { openVolume(raw, options); }, {raw, "size 123 bytes, expected 1048576 for 64x64x64 f32"});
    checkInputError([&] { openVolume(raw); }, {raw, "dims and dtype"});
    checkInputError([&] { openVolume((dir / "missing.raw").string(), options); }, {"missing.raw", "no such file"});

    writeText(dir / "bad.json", R"({"format": "voxstream-raw", "version": 1, "file": "vol.raw", "dims": [1, 2)");
    checkInputError([&] { openVolume((dir / "bad.json").string()); }, {"bad.json", "malformed JSON"});
    writeText(dir / "vol.raw.json", "{ nope");
    checkInputError([&] { openVolume(raw); }, {"vol.raw.json", "malformed JSON"});
    fs::remove(dir / "vol.raw.json");

    writeText(dir / "zero.json", R"({"format": "voxstream-raw", "version": 1, "file": "vol.raw", "dims": [123, 1, 1],
                                     "dtype": "u8", "spacing": [1, 0, 1]})");
    checkInputError([&] { openVolume((dir / "zero.json").string()); }, {"zero.json", "spacing"});
    writeText(dir / "dims.json", R"({"format": "voxstream-raw", "version": 1, "file": "vol.raw", "dims": [123, 0, 1],
                                     "dtype": "u8"})");
    checkInputError([&] { openVolume((dir / "dims.json").string()); }, {"dims.json", ">= 1"});
    writeText(dir / "huge.json", R"({"format": "voxstream-raw", "version": 1, "file": "vol.raw",
                                     "dims": [4000000000, 4000000000, 4000000000], "dtype": "u8"})");
    checkInputError([&] { openVolume((dir / "huge.json").string()); }, {"huge.json", "too large"});
    writeText(dir / "type.json", R"({"format": "voxstream-raw", "version": 1, "file": "vol.raw", "dims": [123, 1, 1],
                                     "dtype": "c64"})");
    checkInputError([&] { openVolume((dir / "type.json").string()); }, {"type.json", "c64"});
    writeText(dir / "nofile.json", R"({"format": "voxstream-raw", "version": 1, "dims": [123, 1, 1], "dtype": "u8"})");
    checkInputError([&] { openVolume((dir / "nofile.json").string()); }, {"nofile.json", "file"});
    writeText(dir / "other.json", R"({"format": "nrrd", "version": 1})");
    checkInputError([&] { openVolume((dir / "other.json").string()); }, {"other.json", "voxstream-raw"});

    writeText(dir / "ok.json", R"({"format": "voxstream-raw", "version": 1, "file": "vol.raw", "dims": [123, 1, 1],
                                   "dtype": "u8"})");
    CHECK(openVolume((dir / "ok.json").string())->info().voxelCount() == 123);
}

TEST_CASE("Unusable write targets throw an InputError that names them")
{
    //! Missing folder, bad geometry, an HDF5 name without a dataset.
    const fs::path dir = scratch("write_errors");
    VolumeInfo info;
    info.dims = {2, 2, 2};
    const std::string missing = (dir / "no" / "such").string();
    checkInputError([&] { createVolume(missing + "/v.raw", info); }, {missing, "does not exist"});
    checkInputError([&] { createVolume(missing + "/v.h5:/v", info); }, {missing, "does not exist"});
    checkInputError([&] { createVolume((dir / "v.h5").string(), info); }, {"v.h5", ":/"});

    VolumeInfo flat = info;
    flat.spacing = {1.0, 0.0, 1.0};
    checkInputError([&] { createVolume((dir / "f.raw").string(), flat); }, {"f.raw", "spacing"});
    VolumeInfo empty = info;
    empty.dims = {2, 0, 2};
    checkInputError([&] { createVolume((dir / "e.h5").string() + ":/e", empty); }, {"e.h5", ">= 1"});
    CHECK(fs::is_empty(dir));
}

TEST_CASE("Dtype names parse as sidecars and the CLI spell them, and voxel counts are checked")
{
    //! parseDType takes our names and numpy's; checkedVoxelCount rejects volumes past 2^42
    //! voxels. (The CLI's "X,Y,Z" text: tests/tools/test_cli_values.cpp.)
    CHECK(parseDType("u16") == DType::U16);
    CHECK(parseDType("float32") == DType::F32);
    CHECK_THROWS_AS(parseDType("f16"), vx::InputError);
    for (DType t : {DType::U8, DType::I8, DType::U16, DType::I16, DType::U32, DType::I32, DType::F32, DType::F64}) {
        CHECK(parseDType(dtypeName(t)) == t);
    }
    checkInputError([] { checkedVoxelCount({1 << 30, 1 << 30, 1 << 30}, DType::F32, "big"); }, {"big", "too large"});
}
