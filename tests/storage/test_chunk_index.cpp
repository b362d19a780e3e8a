// Lock-free chunk reads: the chunk table voxstream reads from the file (storage/chunk_index.hpp)
// against HDF5's own H5Dget_chunk_info, and volume reads through it against H5Dread_chunk.
#include <doctest/doctest.h>

#include <fcntl.h>
#include <hdf5.h>
#include <sys/mman.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "pipeline/error.hpp"
#include "storage/brick_store.hpp"
#include "storage/chunk_index.hpp"
#include "storage/dtype.hpp"
#include "storage/volume.hpp"
#include "../scratch_dir.hpp"

namespace fs = std::filesystem;
using namespace vx::storage;

namespace {

fs::path scratch(const std::string& name)
{
    return vx::test::scratchDir(fs::path("chunk_index_scratch") / name);
}

/// How one test dataset is laid out and which part of it is written.
struct Spec {
    std::string name;
    std::vector<hsize_t> dims;  ///< z y x
    std::vector<hsize_t> chunk; ///< z y x
    bool f32 = true;            ///< else u16
    bool deflate = false;
    std::vector<hsize_t> writeLo = {}, writeCount = {}; ///< empty: all of it
    bool unlimitedZ = false;    ///< an unlimited first dimension (extensible array in 1.10 files)
    bool unlimitedAll = false;  ///< every dimension unlimited (version 2 B-tree)
    bool earlyAlloc = false;    ///< H5D_ALLOC_TIME_EARLY, no filter: the implicit index
};

float valueAt(const Spec& s, hsize_t z, hsize_t y, hsize_t x)
{
    if (s.f32) return float(std::sin(0.3 * double(x)) * std::cos(0.17 * double(y)) + 0.01 * double(z));
    return float((x * 7 + y * 131 + z * 1031) % 65536);
}

/// The values a reader must return: written voxels, 0 (the fill value) elsewhere.
std::vector<float> expected(const Spec& s)
{
    std::vector<float> v(std::size_t(s.dims[0] * s.dims[1] * s.dims[2]), 0.0f);
    const std::vector<hsize_t> lo = s.writeLo.empty() ? std::vector<hsize_t>{0, 0, 0} : s.writeLo;
    const std::vector<hsize_t> n = s.writeCount.empty() ? s.dims : s.writeCount;
    for (hsize_t z = lo[0]; z < lo[0] + n[0]; ++z)
        for (hsize_t y = lo[1]; y < lo[1] + n[1]; ++y)
            for (hsize_t x = lo[2]; x < lo[2] + n[2]; ++x)
                v[std::size_t((z * s.dims[1] + y) * s.dims[2] + x)] = valueAt(s, z, y, x);
    return v;
}

/// Writes every spec as a dataset of one file (HDF5 1.10 format unless earliest).
void writeFile(const fs::path& path, const std::vector<Spec>& specs, bool earliest = false, hsize_t userblock = 0)
{
    const hid_t fapl = H5Pcreate(H5P_FILE_ACCESS);
    REQUIRE(H5Pset_libver_bounds(fapl, earliest ? H5F_LIBVER_EARLIEST : H5F_LIBVER_V110, H5F_LIBVER_V110) >= 0);
    const hid_t fcpl = H5Pcreate(H5P_FILE_CREATE);
    if (userblock) REQUIRE(H5Pset_userblock(fcpl, userblock) >= 0);
    const hid_t file = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, fcpl, fapl);
    REQUIRE(file >= 0);
    for (const Spec& s : specs) {
        std::vector<hsize_t> maxDims = s.dims;
        if (s.unlimitedZ) maxDims[0] = H5S_UNLIMITED;
        if (s.unlimitedAll) maxDims.assign(3, H5S_UNLIMITED);
        const hid_t space = H5Screate_simple(3, s.dims.data(), maxDims.data());
        const hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
        REQUIRE(H5Pset_chunk(dcpl, 3, s.chunk.data()) >= 0);
        if (s.deflate) REQUIRE(H5Pset_deflate(dcpl, 4) >= 0);
        if (s.earlyAlloc) REQUIRE(H5Pset_alloc_time(dcpl, H5D_ALLOC_TIME_EARLY) >= 0);
        const hid_t type = s.f32 ? H5T_IEEE_F32LE : H5T_STD_U16LE;
        const hid_t dset = H5Dcreate2(file, s.name.c_str(), type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT);
        REQUIRE(dset >= 0);
        const std::vector<hsize_t> lo = s.writeLo.empty() ? std::vector<hsize_t>{0, 0, 0} : s.writeLo;
        const std::vector<hsize_t> n = s.writeCount.empty() ? s.dims : s.writeCount;
        std::vector<float> values;
        for (hsize_t z = lo[0]; z < lo[0] + n[0]; ++z)
            for (hsize_t y = lo[1]; y < lo[1] + n[1]; ++y)
                for (hsize_t x = lo[2]; x < lo[2] + n[2]; ++x) values.push_back(valueAt(s, z, y, x));
        if (values.empty()) {
            H5Dclose(dset);
            H5Pclose(dcpl);
            H5Sclose(space);
            continue;
        }
        const hid_t fileSpace = H5Dget_space(dset);
        REQUIRE(H5Sselect_hyperslab(fileSpace, H5S_SELECT_SET, lo.data(), nullptr, n.data(), nullptr) >= 0);
        const hid_t memSpace = H5Screate_simple(3, n.data(), nullptr);
        REQUIRE(H5Dwrite(dset, H5T_NATIVE_FLOAT, memSpace, fileSpace, H5P_DEFAULT, values.data()) >= 0);
        H5Sclose(memSpace);
        H5Sclose(fileSpace);
        H5Dclose(dset);
        H5Pclose(dcpl);
        H5Sclose(space);
    }
    REQUIRE(H5Fclose(file) >= 0);
    H5Pclose(fcpl);
    H5Pclose(fapl);
}

/// readChunkTable on one dataset of a file, as Hdf5VolumeSource calls it.
std::optional<vx::storage::h5::ChunkTable> tableOf(const fs::path& path, const std::string& dataset,
                                                  std::string* whyNot = nullptr)
{
    const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
    REQUIRE(file >= 0);
    const hid_t dset = H5Dopen2(file, dataset.c_str(), H5P_DEFAULT);
    REQUIRE(dset >= 0);
    const hid_t type = H5Dget_type(dset);
    const hid_t dcpl = H5Dget_create_plist(dset);
    const hid_t space = H5Dget_space(dset);
    vx::storage::h5::ChunkIndexExpect e;
    e.dims.resize(3);
    e.chunk.resize(3);
    H5Sget_simple_extent_dims(space, e.dims.data(), nullptr);
    H5Pget_chunk(dcpl, 3, e.chunk.data());
    e.elementSize = H5Tget_size(type);
    e.filtered = H5Pget_nfilters(dcpl) > 0;
    const std::size_t bytes = std::size_t(e.chunk[0] * e.chunk[1] * e.chunk[2]) * e.elementSize;
    e.maxStoredBytes = bytes + bytes / 8 + (64u << 10);
    const int fd = ::open(path.c_str(), O_RDONLY);
    REQUIRE(fd >= 0);
    auto table = vx::storage::h5::readChunkTable(dset, fd, e, whyNot);
    ::close(fd);
    H5Sclose(space);
    H5Pclose(dcpl);
    H5Tclose(type);
    H5Dclose(dset);
    H5Fclose(file);
    return table;
}

/// Every chunk of the table against H5Dget_chunk_info: same address (plus the userblock),
/// size and mask for written chunks, size 0 for the rest.
void checkTableAgainstHdf5(const fs::path& path, const std::string& dataset, const vx::storage::h5::ChunkTable& table,
                           hsize_t userblock = 0)
{
    const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
    const hid_t dset = H5Dopen2(file, dataset.c_str(), H5P_DEFAULT);
    const hid_t space = H5Dget_space(dset);
    const hid_t dcpl = H5Dget_create_plist(dset);
    hsize_t dims[3], chunk[3];
    H5Sget_simple_extent_dims(space, dims, nullptr);
    H5Pget_chunk(dcpl, 3, chunk);
    hsize_t grid[3];
    for (int a = 0; a < 3; ++a) grid[a] = (dims[a] + chunk[a] - 1) / chunk[a];
    REQUIRE(table.chunks.size() == grid[0] * grid[1] * grid[2]);
    hsize_t n = 0;
    REQUIRE(H5Dget_num_chunks(dset, space, &n) >= 0);
    std::vector<bool> seen(table.chunks.size(), false);
    for (hsize_t i = 0; i < n; ++i) {
        hsize_t offset[3];
        unsigned mask = 0;
        haddr_t addr = 0;
        hsize_t size = 0;
        REQUIRE(H5Dget_chunk_info(dset, space, i, offset, &mask, &addr, &size) >= 0);
        const std::size_t linear =
            std::size_t(((offset[0] / chunk[0]) * grid[1] + offset[1] / chunk[1]) * grid[2] + offset[2] / chunk[2]);
        CAPTURE(linear);
        REQUIRE(linear < table.chunks.size());
        seen[linear] = true;
        CHECK(table.chunks[linear].address == addr + userblock);
        CHECK(table.chunks[linear].size == size);
        CHECK(table.chunks[linear].filterMask == mask);
    }
    std::size_t unwritten = 0;
    for (std::size_t i = 0; i < seen.size(); ++i) {
        if (!seen[i]) {
            CHECK(table.chunks[i].size == 0);
            ++unwritten;
        }
    }
    CHECK(unwritten == table.chunks.size() - n);
    H5Pclose(dcpl);
    H5Sclose(space);
    H5Dclose(dset);
    H5Fclose(file);
}

/// The whole volume as read by voxstream, with or without its own chunk index.
/// How the chunks of a dataset voxstream indexes itself are read (OpenOptions::chunkReads):
/// from the mapped file (the default), with pread, or through HDF5 under its lock.
using Reads = ChunkReads;

std::vector<float> readAll(const std::string& spec, Reads reads, std::string* readPath = nullptr)
{
    OpenOptions options;
    options.chunkReads = reads;
    const auto v = openVolume(spec, options);
    if (readPath) *readPath = v->info().readPath;
    const Index3 d = v->info().dims;
    std::vector<float> out(std::size_t(d[0] * d[1] * d[2]));
    v->read({0, 0, 0}, d, out);
    // And one box across chunk borders, which goes through the chunk cache.
    const Index3 lo{d[0] / 3, d[1] / 3, d[2] / 3};
    const Index3 n{std::max<std::int64_t>(1, d[0] / 2), std::max<std::int64_t>(1, d[1] / 2), std::max<std::int64_t>(1, d[2] / 2)};
    std::vector<float> box(std::size_t(n[0] * n[1] * n[2]));
    v->read(lo, n, box);
    for (std::int64_t z = 0; z < n[2]; ++z)
        for (std::int64_t y = 0; y < n[1]; ++y)
            for (std::int64_t x = 0; x < n[0]; ++x)
                REQUIRE(box[std::size_t((z * n[1] + y) * n[0] + x)] ==
                        out[std::size_t(((lo[2] + z) * d[1] + lo[1] + y) * d[0] + lo[0] + x)]);
    return out;
}

constexpr const char* kMapped = "chunks decoded by voxstream, read from the mapped file without the HDF5 lock";
constexpr const char* kLockFree = "chunks decoded by voxstream, read without the HDF5 lock";
constexpr const char* kLocked = "chunks decoded by voxstream";

} // namespace

TEST_CASE("lookup3 matches Bob Jenkins' hashlittle test vectors")
{
    //! HDF5 checksums its metadata with hashlittle (initval 0); lookup3.c's own driver values.
    CHECK(vx::storage::h5::lookup3("", 0, 0) == 0xdeadbeefu);
    CHECK(vx::storage::h5::lookup3("", 0, 0xdeadbeef) == 0xbd5b7ddeu);
    CHECK(vx::storage::h5::lookup3("Four score and seven years ago", 30, 0) == 0x17770551u);
    CHECK(vx::storage::h5::lookup3("Four score and seven years ago", 30, 1) == 0xcd628161u);
}

TEST_CASE("The chunk table read from the file equals H5Dget_chunk_info, and reads equal H5Dread_chunk's")
{
    //! Fixed-array stores of several shapes: one chunk (single-chunk index), fewer chunks than a
    //! page, several pages (some never initialized), partial edge chunks, u16 and f32,
    //! deflate and no filter, unwritten chunks, and a userblock.
    const std::vector<Spec> specs = {
        {"one_chunk", {8, 8, 8}, {8, 8, 8}, true, true},
        {"one_chunk_raw", {8, 8, 8}, {8, 8, 8}, false, false},
        {"few_u16", {40, 40, 40}, {8, 8, 8}, false, true},
        {"paged_f32", {50, 50, 50}, {4, 4, 4}, true, true},              // 13^3 = 2197 chunks, 3 pages, edges
        {"paged_u16_raw", {50, 48, 44}, {4, 4, 4}, false, false},         // unfiltered entries
        {"paged_sparse", {50, 50, 50}, {4, 4, 4}, true, true, {0, 0, 0}, {5, 50, 50}}, // pages 1, 2 never written
        {"holes", {40, 40, 40}, {4, 4, 4}, false, true, {10, 3, 17}, {20, 11, 9}},   // most chunks unwritten
        {"empty", {20, 20, 20}, {4, 4, 4}, true, true, {0, 0, 0}, {0, 0, 0}},        // nothing written
    };
    for (const hsize_t userblock : {hsize_t(0), hsize_t(1024)}) {
        CAPTURE(userblock);
        const fs::path dir = scratch("shapes_" + std::to_string(userblock));
        const fs::path file = dir / "v.h5";
        writeFile(file, specs, false, userblock);
        for (const Spec& s : specs) {
            CAPTURE(s.name);
            std::string why;
            const auto table = tableOf(file, "/" + s.name, &why);
            CAPTURE(why);
            REQUIRE(table.has_value());
            CHECK(std::string(table->indexType) == (s.name.rfind("one_chunk", 0) == 0 ? "single chunk" : "fixed array"));
            if (s.name.rfind("paged", 0) == 0) CHECK(table->pages >= 2);
            checkTableAgainstHdf5(file, "/" + s.name, *table, userblock);

            const std::string spec = file.string() + ":/" + s.name;
            std::string fastPath, preadPath, lockedPath;
            const std::vector<float> fast = readAll(spec, Reads::Mapped, &fastPath);
            const std::vector<float> pread = readAll(spec, Reads::Pread, &preadPath);
            const std::vector<float> locked = readAll(spec, Reads::Locked, &lockedPath);
            CHECK(fastPath == kMapped);
            CHECK(preadPath == kLockFree);
            CHECK(lockedPath == kLocked);
            CHECK(fast == pread);
            CHECK(fast == locked);
            CHECK(fast == expected(s));
        }
    }
}

TEST_CASE("Brick stores get a chunk table for every level, and read the same without the lock")
{
    //! What voxstream brick writes (zstd, H5Dwrite_chunk, 1.10 format): level 0 paged, the last
    //! level one chunk.
    const fs::path dir = scratch("store");
    const Spec input{"v", {80, 90, 100}, {16, 16, 16}, true, false};
    for (const bool f32 : {true, false}) {
        CAPTURE(f32);
        Spec in = input;
        in.f32 = f32;
        writeFile(dir / "in.h5", {in});
        const auto source = openVolume((dir / "in.h5").string() + ":/v");
        BrickStoreOptions o;
        o.chunk = 8;
        o.memoryBytes = 64ull << 20;
        const fs::path store = dir / (f32 ? "f32.h5" : "u16.h5");
        const BrickStoreReport r = writeBrickStore(*source, store.string(), o);
        REQUIRE(r.levels >= 3);
        for (int k = 0; k < r.levels; ++k) {
            CAPTURE(k);
            const std::string name = "/levels/" + std::to_string(k);
            std::string why;
            const auto table = tableOf(store, name, &why);
            CAPTURE(why);
            REQUIRE(table.has_value());
            if (k == 0) CHECK(table->pages >= 2); // 13 x 12 x 10 chunks
            if (k == r.levels - 1) CHECK(std::string(table->indexType) == "single chunk");
            checkTableAgainstHdf5(store, name, *table);
            std::string fastPath;
            const std::vector<float> fast = readAll(store.string() + ":" + name, Reads::Mapped, &fastPath);
            CHECK(fastPath == kMapped);
            CHECK(fast == readAll(store.string() + ":" + name, Reads::Pread));
            CHECK(fast == readAll(store.string() + ":" + name, Reads::Locked));
            if (k == 0) CHECK(fast == expected(in));
        }
    }
}

TEST_CASE("Datasets without a fixed-array index fall back to H5Dread_chunk and read correctly")
{
    //! B-tree v1 (earliest format), extensible array (unlimited z), v2 B-tree (all unlimited),
    //! implicit index (early allocation, no filter): no table, same values as written.
    const fs::path dir = scratch("fallback");
    const std::vector<Spec> v110 = {
        {"unlimited_z", {30, 20, 20}, {8, 8, 8}, true, true, {}, {}, true},
        {"unlimited_all", {30, 20, 20}, {8, 8, 8}, false, true, {}, {}, false, true},
        {"implicit", {30, 20, 20}, {8, 8, 8}, false, false, {}, {}, false, false, true},
    };
    const std::vector<Spec> earliest = {{"btree", {30, 20, 20}, {8, 8, 8}, true, true, {4, 0, 0}, {10, 20, 20}}};
    writeFile(dir / "v110.h5", v110);
    writeFile(dir / "earliest.h5", earliest, true);
    const auto check = [&](const fs::path& file, const Spec& s, const char* reason) {
        CAPTURE(s.name);
        std::string why;
        CHECK_FALSE(tableOf(file, "/" + s.name, &why).has_value());
        CHECK(why.find(reason) != std::string::npos);
        std::string path;
        CHECK(readAll(file.string() + ":/" + s.name, Reads::Mapped, &path) == expected(s));
        CHECK(path == kLocked);
    };
    check(dir / "v110.h5", v110[0], "extensible array");
    check(dir / "v110.h5", v110[1], "B-tree");
    check(dir / "v110.h5", v110[2], "implicit");
    check(dir / "earliest.h5", earliest[0], "version");
}

TEST_CASE("A fixed-array data block that fails its checksum falls back, and HDF5 reports the corruption")
{
    //! A flipped byte in the index must never send a read to the wrong place: the table is
    //! refused and H5Dread_chunk (which checks the same checksum) names the file as corrupt.
    const fs::path dir = scratch("checksum");
    const Spec s{"v", {40, 40, 40}, {8, 8, 8}, true, true};
    writeFile(dir / "v.h5", {s});
    const auto table = tableOf(dir / "v.h5", "/v");
    REQUIRE(table.has_value());
    REQUIRE(table->pages == 0);
    REQUIRE(table->dataBlockAddress > 0);
    {
        std::fstream f(dir / "v.h5", std::ios::in | std::ios::out | std::ios::binary);
        f.seekp(std::streamoff(table->dataBlockAddress + 6 + 8 + 2)); // inside the first entry's address
        char c = 0;
        f.seekg(f.tellp());
        f.get(c);
        f.seekp(std::streamoff(table->dataBlockAddress + 6 + 8 + 2));
        f.put(char(c ^ 0x40));
    }
    std::string why;
    CHECK_FALSE(tableOf(dir / "v.h5", "/v", &why).has_value());
    CHECK(why.find("checksum") != std::string::npos);
    const auto v = openVolume((dir / "v.h5").string() + ":/v");
    CHECK(v->info().readPath == kLocked);
    std::vector<float> out(40 * 40 * 40);
    CHECK_THROWS_AS(v->read({0, 0, 0}, {40, 40, 40}, out), vx::InputError);
}

TEST_CASE("A prefetched box is decoded ahead: its read then decodes nothing and returns the same voxels")
{
    //! The CUDA backend decodes the chunks of batches ahead of their loads (GpuBrickSource): a
    //! read after prefetch() must find every chunk in the cache. A box outside the volume is
    //! left for read() to refuse.
    const fs::path dir = scratch("prefetch");
    const Spec in{"v", {80, 90, 100}, {16, 16, 16}, true, false};
    writeFile(dir / "in.h5", {in});
    const std::string spec = (dir / "in.h5").string() + ":/v";
    const auto v = openVolume(spec);
    REQUIRE(v->info().readPath == kMapped);
    REQUIRE(v->cacheCapacity() > 0);
    const Index3 lo{10, 20, 30}, n{40, 33, 21}; // chunks x 0-3, y 1-3, z 1-3
    v->prefetch(lo, n);
    const VolumeSource::IoCounters prefetched = v->ioCounters();
    CHECK(prefetched.cacheMisses == 4 * 3 * 3);
    CHECK(prefetched.bytesDecoded == 36u * 16 * 16 * 16 * sizeof(float));
    std::vector<float> box(std::size_t(n[0] * n[1] * n[2]));
    v->read(lo, n, box);
    const VolumeSource::IoCounters read = v->ioCounters();
    CHECK(read.cacheMisses == prefetched.cacheMisses);
    CHECK(read.bytesDecoded == prefetched.bytesDecoded);
    CHECK(read.cacheHits == prefetched.cacheHits + 36);
    const auto fresh = openVolume(spec);
    std::vector<float> direct(box.size());
    fresh->read(lo, n, direct);
    CHECK(box == direct);
    v->prefetch({90, 0, 0}, {20, 10, 10}); // past x = 100: nothing decoded, nothing thrown
    CHECK(v->ioCounters().cacheMisses == read.cacheMisses);
}

TEST_CASE("A mapped file that shrinks while open gives an input error, not SIGBUS")
{
    //! Chunks are read from the mapped file; pages past a new end cannot be read. Where the
    //! kernel reports that (MADV_POPULATE_READ, Linux 5.14 on) the read names the chunk.
    const fs::path dir = scratch("shrinks");
    const Spec in{"v", {64, 64, 64}, {16, 16, 16}, true, true};
    writeFile(dir / "in.h5", {in});
    const auto v = openVolume((dir / "in.h5").string() + ":/v");
    REQUIRE(v->info().readPath == kMapped);
#ifdef MADV_POPULATE_READ
    {
        const int fd = ::open((dir / "in.h5").c_str(), O_RDONLY);
        REQUIRE(fd >= 0);
        void* p = ::mmap(nullptr, 4096, PROT_READ, MAP_SHARED, fd, 0);
        const bool supported = p != MAP_FAILED && ::madvise(p, 4096, MADV_POPULATE_READ) == 0;
        if (p != MAP_FAILED) ::munmap(p, 4096);
        ::close(fd);
        if (!supported) {
            MESSAGE("skipped: this kernel has no MADV_POPULATE_READ (a shrunk file would raise SIGBUS)");
            return;
        }
    }
    fs::resize_file(dir / "in.h5", fs::file_size(dir / "in.h5") / 2);
    std::vector<float> all(64 * 64 * 64);
    try {
        v->read({0, 0, 0}, {64, 64, 64}, all);
        FAIL("read past the new end of the file");
    } catch (const vx::InputError& e) {
        CHECK(std::string(e.what()).find("truncated while open") != std::string::npos);
    }
#else
    MESSAGE("skipped: built without MADV_POPULATE_READ");
#endif
}
