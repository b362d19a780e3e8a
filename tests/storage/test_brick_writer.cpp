// The brick-store writer: level geometry, exact round trips of every level through HDF5's own
// direct chunk reads and through openVolume, per-chunk statistics, attributes, the XDMF
// sidecar, and the failures that must leave nothing behind.
#include <doctest/doctest.h>

#include <hdf5.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>
#include <zstd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "pipeline/error.hpp"
#include "storage/brick_store.hpp"
#include "storage/dtype.hpp"
#include "storage/progress.hpp"
#include "storage/store_reader.hpp"
#include "storage/volume.hpp"
#include "storage/xdmf.hpp"
#include "../scratch_dir.hpp"

namespace fs = std::filesystem;
using namespace vx::storage;

namespace {

fs::path scratch(const std::string& name)
{
    return vx::test::scratchDir(fs::path("brick_scratch") / name);
}

std::vector<std::string> folderEntries(const fs::path& dir)
{
    std::vector<std::string> names;
    for (const auto& e : fs::directory_iterator(dir)) {
        names.push_back(e.path().filename().string());
    }
    std::sort(names.begin(), names.end());
    return names;
}

/// A volume held in memory, values already in the stored units of `dtype` (what read()
/// returns for an integer file: integral floats). Optionally does something on the n-th read.
class MemoryVolume final : public VolumeSource {
public:
    MemoryVolume(Index3 dims, DType dtype, std::vector<float> values, std::string name = "memory")
        : m_values(std::move(values))
    {
        m_info.dims = dims;
        m_info.dtype = dtype;
        m_info.spacing = {0.5, 1.0, 2.0};
        m_info.origin = {-1.0, 0.0, 10.0};
        m_info.name = std::move(name);
    }
    const VolumeInfo& info() const noexcept override { return m_info; }
    void read(const Index3& lo, const Index3& count, std::span<float> dst) const override
    {
        if (m_onRead && ++m_reads == m_onReadAt) {
            m_onRead();
        }
        const Index3& d = m_info.dims;
        std::size_t out = 0;
        for (std::int64_t z = lo[2]; z < lo[2] + count[2]; ++z) {
            for (std::int64_t y = lo[1]; y < lo[1] + count[1]; ++y) {
                const float* row = m_values.data() + (z * d[1] + y) * d[0] + lo[0];
                std::memcpy(dst.data() + out, row, std::size_t(count[0]) * sizeof(float));
                out += std::size_t(count[0]);
            }
        }
    }
    /// f runs on the n-th read from now (counted afresh: reads of an earlier, failed run may
    /// still have been in flight when it stopped).
    void onRead(int n, std::function<void()> f)
    {
        m_reads = 0;
        m_onReadAt = n;
        m_onRead = std::move(f);
    }
    const std::vector<float>& values() const { return m_values; }

private:
    VolumeInfo m_info;
    std::vector<float> m_values;
    mutable std::atomic<int> m_reads{0};
    int m_onReadAt = 0;
    std::function<void()> m_onRead;
};

/// Fills each dtype's range, with structure (so levels differ) and, for floats, a few
/// non-finite voxels that statistics and value ranges must skip.
MemoryVolume patternVolume(DType t, Index3 d, bool nonFinite = false)
{
    std::vector<float> v(std::size_t(d[0] * d[1] * d[2]));
    for (std::int64_t k = 0; k < d[2]; ++k) {
        for (std::int64_t j = 0; j < d[1]; ++j) {
            for (std::int64_t i = 0; i < d[0]; ++i) {
                const double s = std::sin(0.21 * i) * std::cos(0.13 * j) + 0.3 * std::sin(0.07 * k + 0.05 * i * j);
                float value = 0;
                switch (t) {
                case DType::U8:
                    value = static_cast<float>(quantize(t, 127.5 + 127.5 * s / 1.3));
                    break;
                case DType::U16:
                    value = static_cast<float>(quantize(t, (i * 13 + j * 101 + k * 1009) % 65536));
                    break;
                case DType::I16:
                    value = static_cast<float>(quantize(t, 30000.0 * s / 1.3));
                    break;
                default:
                    value = static_cast<float>(s * 1000.0 + 0.001 * k);
                }
                v[std::size_t((k * d[1] + j) * d[0] + i)] = value;
            }
        }
    }
    if (nonFinite) {
        v[5] = std::numeric_limits<float>::quiet_NaN();
        v[v.size() / 2] = std::numeric_limits<float>::infinity();
        v[v.size() - 3] = -std::numeric_limits<float>::infinity();
    }
    return MemoryVolume(d, t, std::move(v));
}

// ---- reading the store back through HDF5's direct chunk reads and zstd, independently ----

struct Dataset {
    hid_t file = -1;
    hid_t dset = -1;
    Dataset(const fs::path& path, const std::string& name)
    {
        file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
        REQUIRE(file >= 0);
        dset = H5Dopen2(file, name.c_str(), H5P_DEFAULT);
        REQUIRE(dset >= 0);
    }
    ~Dataset()
    {
        H5Dclose(dset);
        H5Fclose(file);
    }
    std::vector<hsize_t> dims() const
    {
        hid_t space = H5Dget_space(dset);
        std::vector<hsize_t> d(static_cast<std::size_t>(H5Sget_simple_extent_ndims(space)));
        H5Sget_simple_extent_dims(space, d.data(), nullptr);
        H5Sclose(space);
        return d;
    }
    std::vector<double> attribute(const char* name) const
    {
        hid_t a = H5Aopen(dset, name, H5P_DEFAULT);
        REQUIRE(a >= 0);
        hid_t space = H5Aget_space(a);
        std::vector<double> v(static_cast<std::size_t>(std::max<hssize_t>(1, H5Sget_simple_extent_npoints(space))));
        H5Aread(a, H5T_NATIVE_DOUBLE, v.data());
        H5Sclose(space);
        H5Aclose(a);
        return v;
    }
};

/// A whole level as float (x fastest), decoded here from the raw chunks: zstd, then unshuffle.
std::vector<float> readLevelRaw(const fs::path& store, int k, DType t, Index3& dims, bool& shuffled)
{
    Dataset d(store, "/levels/" + std::to_string(k));
    const std::vector<hsize_t> zyx = d.dims();
    dims = {std::int64_t(zyx[2]), std::int64_t(zyx[1]), std::int64_t(zyx[0])};
    hid_t dcpl = H5Dget_create_plist(d.dset);
    hsize_t chunk[3] = {};
    REQUIRE(H5Pget_chunk(dcpl, 3, chunk) == 3);
    const int nfilters = H5Pget_nfilters(dcpl);
    shuffled = false;
    bool zstd = false;
    for (int i = 0; i < nfilters; ++i) {
        unsigned flags = 0;
        std::size_t ncd = 4;
        unsigned cd[4] = {};
        const H5Z_filter_t id = H5Pget_filter2(dcpl, unsigned(i), &flags, &ncd, cd, 0, nullptr, nullptr);
        if (id == H5Z_FILTER_SHUFFLE) {
            CHECK(i == 0); // shuffle runs before zstd
            shuffled = true;
        } else {
            CHECK(id == 32015);
            zstd = true;
        }
    }
    H5Pclose(dcpl);
    CHECK(zstd);
    const std::size_t es = dtypeSize(t);
    const std::size_t chunkElems = std::size_t(chunk[0] * chunk[1] * chunk[2]);
    std::vector<float> out(std::size_t(dims[0] * dims[1] * dims[2]));
    std::vector<std::byte> raw, plain(chunkElems * es), bytes(chunkElems * es);
    std::vector<float> values(chunkElems);
    for (hsize_t z0 = 0; z0 < zyx[0]; z0 += chunk[0]) {
        for (hsize_t y0 = 0; y0 < zyx[1]; y0 += chunk[1]) {
            for (hsize_t x0 = 0; x0 < zyx[2]; x0 += chunk[2]) {
                const hsize_t offset[3] = {z0, y0, x0};
                hsize_t size = 0;
                REQUIRE(H5Dget_chunk_storage_size(d.dset, offset, &size) >= 0);
                raw.resize(size);
                std::uint32_t mask = 99;
                REQUIRE(H5Dread_chunk(d.dset, H5P_DEFAULT, offset, &mask, raw.data()) >= 0);
                CHECK(mask == 0);
                REQUIRE(ZSTD_decompress(plain.data(), plain.size(), raw.data(), raw.size()) == plain.size());
                if (shuffled) {
                    const std::size_t n = chunkElems;
                    for (std::size_t e = 0; e < n; ++e) {
                        for (std::size_t b = 0; b < es; ++b) {
                            bytes[e * es + b] = plain[b * n + e];
                        }
                    }
                } else {
                    bytes = plain;
                }
                convertToFloat(t, bytes, values);
                for (hsize_t z = z0; z < std::min(zyx[0], z0 + chunk[0]); ++z) {
                    for (hsize_t y = y0; y < std::min(zyx[1], y0 + chunk[1]); ++y) {
                        for (hsize_t x = x0; x < std::min(zyx[2], x0 + chunk[2]); ++x) {
                            out[std::size_t((z * zyx[1] + y) * zyx[2] + x)] =
                                values[std::size_t(((z - z0) * chunk[1] + (y - y0)) * chunk[2] + (x - x0))];
                        }
                    }
                }
                // The padding of edge chunks is the fill value.
                for (hsize_t z = 0; z < chunk[0]; ++z) {
                    for (hsize_t y = 0; y < chunk[1]; ++y) {
                        for (hsize_t x = 0; x < chunk[2]; ++x) {
                            if (z0 + z >= zyx[0] || y0 + y >= zyx[1] || x0 + x >= zyx[2]) {
                                REQUIRE(values[std::size_t((z * chunk[1] + y) * chunk[2] + x)] == 0.0f);
                            }
                        }
                    }
                }
            }
        }
    }
    return out;
}

/// The 2x box filter the format defines, computed plainly: each parent averages the children
/// that exist, in double, stored as the dtype stores it.
std::vector<float> boxFilter(const std::vector<float>& v, const Index3& d, DType t, Index3& pd)
{
    pd = {(d[0] + 1) / 2, (d[1] + 1) / 2, (d[2] + 1) / 2};
    std::vector<float> out(std::size_t(pd[0] * pd[1] * pd[2]));
    for (std::int64_t z = 0; z < pd[2]; ++z) {
        for (std::int64_t y = 0; y < pd[1]; ++y) {
            for (std::int64_t x = 0; x < pd[0]; ++x) {
                double s = 0;
                int n = 0;
                for (std::int64_t k = 2 * z; k < std::min(2 * z + 2, d[2]); ++k) {
                    for (std::int64_t j = 2 * y; j < std::min(2 * y + 2, d[1]); ++j) {
                        for (std::int64_t i = 2 * x; i < std::min(2 * x + 2, d[0]); ++i) {
                            s += v[std::size_t((k * d[1] + j) * d[0] + i)];
                            ++n;
                        }
                    }
                }
                out[std::size_t((z * pd[1] + y) * pd[0] + x)] = static_cast<float>(quantize(t, s / n));
            }
        }
    }
    return out;
}

/// /stats/K as (ncz, ncy, ncx, 2) doubles.
std::vector<double> readStats(const fs::path& store, int k, std::vector<hsize_t>& dims)
{
    Dataset d(store, "/stats/" + std::to_string(k));
    dims = d.dims();
    REQUIRE(dims.size() == 4);
    std::vector<double> s(std::size_t(dims[0] * dims[1] * dims[2] * dims[3]));
    REQUIRE(H5Dread(d.dset, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, s.data()) >= 0);
    return s;
}

/// Checks every level against the source and the previous level, and every chunk's stats.
void checkStore(const fs::path& store, const MemoryVolume& source, const BrickStoreOptions& o)
{
    const DType t = source.info().dtype;
    std::vector<float> prev = source.values();
    Index3 prevDims = source.info().dims;
    const auto geometry = levelPyramid({prevDims, source.info().spacing, source.info().origin}, o.chunk,
                                       o.levels < 0 ? 64 : o.levels - 1);
    for (int k = 0; k < int(geometry.size()); ++k) {
        CAPTURE(k);
        Index3 dims{};
        bool shuffled = false;
        const std::vector<float> level = readLevelRaw(store, k, t, dims, shuffled);
        CHECK(shuffled == o.shuffle); // in the pipeline when asked for (an identity for 1-byte types)
        CHECK(dims == geometry[std::size_t(k)].dims);
        if (k == 0) {
            REQUIRE(level.size() == prev.size());
            // Bit-exact, NaN included.
            CHECK(std::memcmp(level.data(), prev.data(), level.size() * sizeof(float)) == 0);
        } else {
            Index3 pd{};
            const std::vector<float> expected = boxFilter(prev, prevDims, t, pd);
            REQUIRE(pd == dims);
            std::size_t bad = 0;
            for (std::size_t i = 0; i < level.size(); ++i) {
                const float a = level[i];
                const float e = expected[i];
                const bool same = (std::isnan(a) && std::isnan(e)) || a == e ||
                                  (t == DType::F32 && std::fabs(a - e) <= 1e-6f * std::max(1.0f, std::fabs(e)));
                bad += same ? 0 : 1;
            }
            CHECK(bad == 0);
        }
        // Stats: [min, max] of the finite voxels of chunk + one-voxel apron on the high side.
        std::vector<hsize_t> sd;
        const std::vector<double> stats = readStats(store, k, sd);
        const std::int64_t C = o.chunk;
        CHECK(sd[0] == hsize_t((dims[2] + C - 1) / C));
        CHECK(sd[1] == hsize_t((dims[1] + C - 1) / C));
        CHECK(sd[2] == hsize_t((dims[0] + C - 1) / C));
        std::size_t loose = 0;
        for (hsize_t cz = 0; cz < sd[0]; ++cz) {
            for (hsize_t cy = 0; cy < sd[1]; ++cy) {
                for (hsize_t cx = 0; cx < sd[2]; ++cx) {
                    double lo = std::numeric_limits<double>::infinity();
                    double hi = -lo;
                    const std::int64_t c[3] = {std::int64_t(cx), std::int64_t(cy), std::int64_t(cz)};
                    std::int64_t end[3];
                    for (int a = 0; a < 3; ++a) {
                        end[a] = std::min((c[a] + 1) * C, dims[a] - 1);
                    }
                    for (std::int64_t z = c[2] * C; z <= end[2]; ++z) {
                        for (std::int64_t y = c[1] * C; y <= end[1]; ++y) {
                            for (std::int64_t x = c[0] * C; x <= end[0]; ++x) {
                                const float v = level[std::size_t((z * dims[1] + y) * dims[0] + x)];
                                if (std::isfinite(v)) {
                                    lo = std::min(lo, double(v));
                                    hi = std::max(hi, double(v));
                                }
                            }
                        }
                    }
                    const std::size_t at = std::size_t(((cz * sd[1] + cy) * sd[2] + cx) * 2);
                    REQUIRE(stats[at] <= lo); // brackets the truth...
                    REQUIRE(stats[at + 1] >= hi);
                    loose += (stats[at] == lo && stats[at + 1] == hi) ? 0 : 1; // ...and this writer is exact
                }
            }
        }
        CHECK(loose == 0);
        prev = level;
        prevDims = dims;
    }
}

std::vector<double> rootAttribute(const fs::path& store, const char* name)
{
    hid_t f = H5Fopen(store.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
    REQUIRE(f >= 0);
    hid_t a = H5Aopen(f, name, H5P_DEFAULT);
    REQUIRE(a >= 0);
    hid_t space = H5Aget_space(a);
    std::vector<double> v(static_cast<std::size_t>(std::max<hssize_t>(1, H5Sget_simple_extent_npoints(space))));
    REQUIRE(H5Aread(a, H5T_NATIVE_DOUBLE, v.data()) >= 0);
    H5Sclose(space);
    H5Aclose(a);
    H5Fclose(f);
    return v;
}

std::string rootString(const fs::path& store, const char* name)
{
    hid_t f = H5Fopen(store.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
    hid_t a = H5Aopen(f, name, H5P_DEFAULT);
    REQUIRE(a >= 0);
    hid_t mem = H5Tcopy(H5T_C_S1);
    H5Tset_size(mem, H5T_VARIABLE);
    H5Tset_cset(mem, H5T_CSET_UTF8); // the store's strings are UTF-8; HDF5 converts no charsets
    char* text = nullptr;
    REQUIRE(H5Aread(a, mem, &text) >= 0);
    std::string s(text);
    H5free_memory(text);
    H5Tclose(mem);
    H5Aclose(a);
    H5Fclose(f);
    return s;
}

std::string fileText(const fs::path& p)
{
    std::ifstream in(p);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
}

} // namespace

TEST_CASE("levelPyramid halves each level, rounding odd sizes up, until one chunk holds it")
{
    //! Level geometry is the contract readers and the XDMF sidecar rely on.
    const LevelGeometry l0{{100, 37, 250}, {0.5, 1.0, 2.0}, {-1.0, 0.0, 10.0}};
    const auto levels = levelPyramid(l0, 32);
    REQUIRE(levels.size() == 4);
    CHECK(levels[1].dims == Index3{50, 19, 125});
    CHECK(levels[2].dims == Index3{25, 10, 63});
    CHECK(levels[3].dims == Index3{13, 5, 32}); // the first level that fits in one 32^3 chunk
    for (std::size_t k = 1; k < levels.size(); ++k) {
        for (int a = 0; a < 3; ++a) {
            CHECK(levels[k].spacing[a] == 2 * levels[k - 1].spacing[a]);
            CHECK(levels[k].origin[a] == doctest::Approx(levels[k - 1].origin[a] + 0.5 * levels[k - 1].spacing[a]));
        }
    }
    CHECK(levelPyramid(l0, 32, 1).size() == 2); // maxLevels caps the coarser levels
    CHECK(levelPyramid(l0, 32, 0).size() == 1);
    CHECK(levelPyramid({{64, 64, 64}, {1, 1, 1}, {0, 0, 0}}, 64).size() == 1); // already one chunk
    CHECK(levelPyramid({{65, 1, 1}, {1, 1, 1}, {0, 0, 0}}, 64).size() == 2);
}

TEST_CASE("Every level of a u8, u16 and f32 store round-trips exactly, with exact per-chunk stats")
{
    //! Dims that are no multiple of the chunk, an axis smaller than the chunk, odd sizes at
    //! every level, shuffle on and off: level 0 is the source bit for bit, level k the box
    //! filter of level k - 1, and /stats/K the min/max of each chunk plus its apron.
    struct Case {
        DType dtype;
        Index3 dims;
        int chunk;
        bool shuffle;
        int zstd;
    };
    const Case cases[] = {
        {DType::U8, {100, 37, 250}, 32, false, 3}, {DType::U16, {100, 37, 250}, 64, true, 1},
        {DType::F32, {100, 37, 250}, 32, true, 9}, {DType::F32, {33, 70, 17}, 16, false, 3},
        {DType::I16, {45, 23, 31}, 8, true, 3},
    };
    for (const Case& c : cases) {
        CAPTURE(dtypeName(c.dtype));
        CAPTURE(c.chunk);
        const fs::path dir =
            scratch(std::string("roundtrip_") + std::string(dtypeName(c.dtype)) + "_" + std::to_string(c.chunk));
        const MemoryVolume volume = patternVolume(c.dtype, c.dims, c.dtype == DType::F32);
        BrickStoreOptions o;
        o.chunk = c.chunk;
        o.shuffle = c.shuffle;
        o.zstdLevel = c.zstd;
        o.memoryBytes = 64ull << 20;
        const fs::path store = dir / "store.h5";
        const BrickStoreReport r = writeBrickStore(volume, store.string(), o);
        const auto geometry = levelPyramid({c.dims, {}, {}}, c.chunk);
        CHECK(r.levels == int(geometry.size()));
        CHECK(r.bytesOut > 0);
        CHECK(r.bytesOut < r.bytesIn + std::uint64_t(r.chunks) * 64);
        checkStore(store, volume, o);
        std::vector<std::string> files{"store.h5", "store.xdmf"}; // and no temporaries
        for (int k = 1; k < r.levels; ++k) files.push_back("store.lod" + std::to_string(k) + ".xdmf");
        std::sort(files.begin(), files.end());
        CHECK(folderEntries(dir) == files);
        for (std::string& f : files) fs::remove(dir / f); // (the next case may have fewer levels)
    }
}

TEST_CASE("A store reads back through openVolume, and --levels caps the pyramid")
{
    //! The renderer opens "STORE.h5:/levels/K" like any dataset: same values, chunk shape,
    //! filters, and per-level spacing, origin and value range.
    const fs::path dir = scratch("open");
    const MemoryVolume volume = patternVolume(DType::U16, {70, 40, 90});
    BrickStoreOptions o;
    o.chunk = 16;
    o.levels = 2;
    o.shuffle = true;
    const fs::path store = dir / "s.h5";
    CHECK(writeBrickStore(volume, store.string(), o).levels == 2);
    auto l0 = openVolume(store.string() + ":/levels/0");
    CHECK(l0->info().dims == Index3{70, 40, 90});
    CHECK(l0->info().dtype == DType::U16);
    REQUIRE(l0->info().chunk);
    CHECK(*l0->info().chunk == Index3{16, 16, 16});
    CHECK(l0->info().filters == std::vector<std::string>{"shuffle", "zstd(3)"});
    CHECK(l0->info().spacing == Vec3d{0.5, 1.0, 2.0});
    std::vector<float> all(volume.values().size());
    l0->read({0, 0, 0}, {70, 40, 90}, all);
    CHECK(all == volume.values());
    const auto mm = std::minmax_element(all.begin(), all.end());
    REQUIRE(l0->info().valueRange);
    CHECK(l0->info().valueRange->first == *mm.first);
    CHECK(l0->info().valueRange->second == *mm.second);

    auto l1 = openVolume(store.string() + ":/levels/1");
    CHECK(l1->info().dims == Index3{35, 20, 45});
    CHECK(l1->info().spacing == Vec3d{1.0, 2.0, 4.0});
    CHECK(l1->info().origin[0] == doctest::Approx(-0.75));
    CHECK(l1->info().origin[2] == doctest::Approx(11.0));
    CHECK_THROWS_AS(openVolume(store.string() + ":/levels/2"), vx::InputError);
}

TEST_CASE("The root attributes describe the store and isBrickStore recognizes it")
{
    //! format, format_version, chunk, levels, spacing, origin, value_range (finite voxels
    //! only) and source, as brick_store.hpp documents them.
    const fs::path dir = scratch("attributes");
    const MemoryVolume volume = patternVolume(DType::F32, {40, 30, 20}, true);
    BrickStoreOptions o;
    o.chunk = 16;
    const fs::path store = dir / "a.hdf5";
    writeBrickStore(volume, store.string(), o);
    CHECK(rootString(store, "format") == kStoreFormatName);
    CHECK(rootAttribute(store, "format_version") == std::vector<double>{1});
    CHECK(rootAttribute(store, "chunk") == std::vector<double>{16});
    CHECK(rootAttribute(store, "levels") ==
          std::vector<double>{double(levelPyramid({{40, 30, 20}, {}, {}}, 16).size())});
    CHECK(rootAttribute(store, "spacing") == std::vector<double>{0.5, 1.0, 2.0});
    CHECK(rootAttribute(store, "origin") == std::vector<double>{-1.0, 0.0, 10.0});
    float lo = std::numeric_limits<float>::infinity(), hi = -lo;
    for (float v : volume.values()) {
        if (std::isfinite(v)) {
            lo = std::min(lo, v);
            hi = std::max(hi, v);
        }
    }
    CHECK(rootAttribute(store, "value_range") == std::vector<double>{lo, hi});
    CHECK(rootString(store, "source") == "memory");
    CHECK(isBrickStore(store.string()));
    CHECK_FALSE(isBrickStore((dir / "a.xdmf").string()));
    CHECK_FALSE(isBrickStore((dir / "missing.h5").string()));

    // A plain HDF5 file is not a store.
    const fs::path plain = dir / "plain.h5";
    hid_t f = H5Fcreate(plain.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    H5Fclose(f);
    CHECK_FALSE(isBrickStore(plain.string()));
}

TEST_CASE("Each level's XDMF file describes that level alone, with its geometry in z y x order")
{
    //! ParaView opens STORE.xdmf as level 0 alone (one Domain, one 3DCoRectMesh grid pointing at
    //! STORE.h5:/levels/0): a Domain of several grids would load them as pieces of one dataset,
    //! overlaid. Level K has STORE.lodK.xdmf. ParaView's own reading of them is tests/cli's.
    const fs::path dir = scratch("xdmf");
    const MemoryVolume volume = patternVolume(DType::U8, {100, 37, 250});
    BrickStoreOptions o;
    o.chunk = 32;
    writeBrickStore(volume, (dir / "v.h5").string(), o);
    CHECK(xdmfPathOf(dir / "v.h5", 0) == dir / "v.xdmf");
    CHECK(xdmfPathOf(dir / "v.h5", 2) == dir / "v.lod2.xdmf");
    for (int k = 0; k < 4; ++k) {
        CAPTURE(k);
        const std::string x = fileText(xdmfPathOf(dir / "v.h5", k));
        CHECK(x.find("<Xdmf Version=\"3.0\"") != std::string::npos);
        CHECK(x.find("v.h5:/levels/" + std::to_string(k) + "<") != std::string::npos);
        CHECK(x.find("Name=\"level" + std::to_string(k) + "\"") != std::string::npos);
        std::size_t grids = 0;
        for (std::size_t at = x.find("<Grid "); at != std::string::npos; at = x.find("<Grid ", at + 1)) ++grids;
        CHECK(grids == 1);
        CHECK(x.find("NumberType=\"UChar\" Precision=\"1\"") != std::string::npos);
    }
    CHECK_FALSE(fs::exists(dir / "v.lod4.xdmf"));
    // The same name again with fewer levels: the level files it no longer has are removed,
    // a file of that name that is not one of them stays.
    {
        std::ofstream(dir / "v.lod9.xdmf") << "<?xml version=\"1.0\" ?>\n<Xdmf>someone else's</Xdmf>\n";
        BrickStoreOptions fewer;
        fewer.chunk = 64;
        writeBrickStore(volume, (dir / "v.h5").string(), fewer);
        CHECK(fs::exists(dir / "v.lod2.xdmf"));
        CHECK_FALSE(fs::exists(dir / "v.lod3.xdmf"));
        CHECK(fs::exists(dir / "v.lod9.xdmf"));
        writeBrickStore(volume, (dir / "v.h5").string(), o);
        fs::remove(dir / "v.lod9.xdmf");
    }
    const std::string x0 = fileText(dir / "v.xdmf");
    CHECK(x0.find("Dimensions=\"250 37 100\"") != std::string::npos);
    CHECK(x0.find(">10 0 -1<") != std::string::npos); // level-0 origin, z y x
    CHECK(x0.find(">2 1 0.5<") != std::string::npos); // level-0 spacing, z y x
    CHECK(fileText(dir / "v.lod1.xdmf").find("Dimensions=\"125 19 50\"") != std::string::npos);
    const LevelGeometry one{{2, 3, 4}, {1, 1, 1}, {0, 0, 0}};
    const std::string escaped = brickStoreXdmf("a&b.h5", "d<1>", DType::F32, one, 0);
    CHECK(escaped.find("a&amp;b.h5:/levels/0") != std::string::npos);
    CHECK(escaped.find("Name=\"d&lt;1&gt;\"") != std::string::npos);
    CHECK(escaped.find("Dimensions=\"4 3 2\"") != std::string::npos);
    // the types ParaView's XDMF 3 reader reads at their own width
    const std::pair<DType, const char*> types[] = {
        {DType::U8, "\"UChar\" Precision=\"1\""}, {DType::I8, "\"Char\" Precision=\"1\""},
        {DType::U16, "\"UShort\" Precision=\"2\""}, {DType::I16, "\"Short\" Precision=\"2\""},
        {DType::U32, "\"UInt\" Precision=\"4\""}, {DType::I32, "\"Int\" Precision=\"4\""},
        {DType::F32, "\"Float\" Precision=\"4\""}, {DType::F64, "\"Float\" Precision=\"8\""}};
    for (const auto& [t, text] : types) {
        CAPTURE(text);
        CHECK(brickStoreXdmf("a.h5", "v", t, one, 0).find(std::string("NumberType=") + text) != std::string::npos);
    }
}

TEST_CASE("Bad options and targets throw InputError and leave no file")
{
    //! Validation happens before anything is created; the input is never overwritten.
    const fs::path dir = scratch("errors");
    const MemoryVolume volume = patternVolume(DType::U8, {20, 20, 20});
    const std::string target = (dir / "out.h5").string();
    const auto fails = [&](BrickStoreOptions o, const std::string& out = std::string()) {
        CHECK_THROWS_AS(writeBrickStore(volume, out.empty() ? target : out, o), vx::InputError);
    };
    BrickStoreOptions o;
    o.chunk = 0;
    fails(o);
    o.chunk = 7;
    fails(o);
    o.chunk = 9; // odd
    fails(o);
    o.chunk = 2048;
    fails(o);
    o = {};
    o.zstdLevel = 0;
    fails(o);
    o.zstdLevel = 23;
    fails(o);
    o = {};
    o.levels = 0;
    fails(o);
    o = {};
    o.memoryBytes = 1000; // not even one chunk's working set
    fails(o);
    o = {};
    fails(o, (dir / "no_such_folder" / "out.h5").string());
    fails(o, (dir / "out.txt").string());
    fails(o, target + ":/levels");
    CHECK(folderEntries(dir).empty());

    // Output == input (same inode, under another name too).
    const fs::path input = dir / "in.h5";
    {
        std::ofstream(input) << "x";
    }
    const MemoryVolume named(volume.info().dims, DType::U8, volume.values(), input.string() + ":/v");
    CHECK_THROWS_AS(writeBrickStore(named, input.string(), BrickStoreOptions{}), vx::InputError);
    fs::create_hard_link(input, dir / "alias.h5");
    CHECK_THROWS_AS(writeBrickStore(named, (dir / "alias.h5").string(), BrickStoreOptions{}), vx::InputError);
    CHECK(fileText(input) == "x");
    CHECK(folderEntries(dir) == std::vector<std::string>{"alias.h5", "in.h5"});
}

TEST_CASE("A failing input mid-way removes the temporaries and leaves the target alone")
{
    //! Crash safety: the store appears only when complete; an earlier store stays untouched.
    const fs::path dir = scratch("interrupt");
    MemoryVolume volume = patternVolume(DType::F32, {64, 64, 64});
    BrickStoreOptions o;
    o.chunk = 16;
    const fs::path store = dir / "s.h5";

    volume.onRead(20, [] { throw vx::Error("disk read failed"); });
    CHECK_THROWS_WITH_AS(writeBrickStore(volume, store.string(), o), "disk read failed", vx::Error);
    CHECK(folderEntries(dir).empty());

    {
        std::ofstream(store) << "earlier";
    }
    volume.onRead(30, [] { throw vx::Error("disk read failed"); });
    CHECK_THROWS_AS(writeBrickStore(volume, store.string(), o), vx::Error);
    CHECK(folderEntries(dir) == std::vector<std::string>{"s.h5"});
    CHECK(fileText(store) == "earlier");
    // Signals: tests/pipeline/test_atomic_file.cpp (the temporaries' handlers) and
    // tests/cli/test_brick.py (SIGINT, SIGTERM, SIGHUP and SIGQUIT through the binary).
}

TEST_CASE("A temporary left by a killed run is removed by the next run, a live one is kept")
{
    //! ".<name>.tmp-<pid>" of a pid that no longer exists is garbage.
    const fs::path dir = scratch("stale");
    const pid_t child = ::fork();
    if (child == 0) {
        ::_exit(0);
    }
    int status = 0;
    ::waitpid(child, &status, 0); // now a pid that is not alive
    const fs::path dead = dir / (".s.h5.tmp-" + std::to_string(child));
    const fs::path deadXdmf = dir / (".s.xdmf.tmp-" + std::to_string(child));
    const fs::path alive = dir / ".s.h5.tmp-1"; // init: alive
    for (const fs::path& p : {dead, deadXdmf, alive}) {
        std::ofstream(p) << "partial";
    }
    BrickStoreOptions o;
    o.chunk = 8;
    writeBrickStore(patternVolume(DType::U8, {9, 9, 9}), (dir / "s.h5").string(), o);
    CHECK(folderEntries(dir) == std::vector<std::string>{".s.h5.tmp-1", "s.h5", "s.lod1.xdmf", "s.xdmf"});
}

TEST_CASE("A volume many times the memory budget is written chunk by chunk")
{
    //! --memory bounds the super-blocks, not the volume: 8 MiB of f32 through a 4 MiB budget.
    const fs::path dir = scratch("budget");
    const MemoryVolume volume = patternVolume(DType::F32, {128, 128, 128});
    BrickStoreOptions o;
    o.chunk = 16;
    o.memoryBytes = 4ull << 20;
    const BrickStoreReport r = writeBrickStore(volume, (dir / "b.h5").string(), o);
    CHECK(r.levels == 4);
    checkStore(dir / "b.h5", volume, o);
}

TEST_CASE("The progress bar shows bytes, rate and ETA, and draws nothing when disabled")
{
    //! A frame is one line; a disabled bar still counts.
    const std::string f = ProgressBar::frame("brick", 50'000'000, 100'000'000, 2.0);
    CHECK(f.find("brick") == 0);
    CHECK(f.find(" 50%") != std::string::npos);
    CHECK(f.find("50.0/100.0 MB") != std::string::npos);
    CHECK(f.find("25.0 MB/s") != std::string::npos);
    CHECK(f.find("ETA 0:02") != std::string::npos);
    CHECK(f.find('\n') == std::string::npos);
    ProgressBar off("x", 10, false);
    off.add(4);
    off.finish();
    CHECK(off.done() == 4);
    CHECK_FALSE(off.enabled());
}

TEST_CASE("Store metadata checks refuse what a crafted file may declare before anything is sized")
{
    //! store_checks (storage/store_reader.hpp) run on every value openStore reads from a store;
    //! tests/fuzz store_metadata fuzzes them, these are the cases the hostile corpus uses.
    namespace sc = store_checks;
    const auto refused = [](auto f, const char* words) {
        CHECK_THROWS_WITH_AS(f(), doctest::Contains(words), vx::InputError);
    };
    CHECK(sc::checkRoot(1, 64, 3, "s.h5").chunk == 64);
    refused([] { sc::checkRoot(2, 64, 3, "s.h5"); }, "version");
    refused([] { sc::checkRoot(1, std::nan(""), 3, "s.h5"); }, "chunk");
    refused([] { sc::checkRoot(1, 1e10, 3, "s.h5"); }, "chunk");
    refused([] { sc::checkRoot(1, 16.5, 3, "s.h5"); }, "chunk");
    refused([] { sc::checkRoot(1, 16, 0, "s.h5"); }, "levels");
    refused([] { sc::checkRoot(1, 16, 65, "s.h5"); }, "levels");

    const Index3 dims{40, 30, 20};
    const Index3 grid = sc::checkLevel("s.h5:/levels/0", 0, dims, Index3{16, 16, 16}, nullptr, 16);
    CHECK(grid == Index3{3, 2, 2});
    CHECK(sc::checkLevel("s.h5:/levels/1", 1, {20, 15, 10}, Index3{16, 15, 10}, &dims, 16) == Index3{2, 1, 1});
    refused([&] { sc::checkLevel("s.h5:/levels/1", 1, {20, 16, 10}, Index3{16, 16, 10}, &dims, 16); }, "halve");
    refused([] { sc::checkLevel("s.h5:/levels/0", 0, {1, 1, std::int64_t(1) << 40}, Index3{1, 1, 16}, nullptr, 16); },
            "not valid");
    refused([] { sc::checkLevel("s.h5:/levels/0", 0, {40, 30, 20}, std::nullopt, nullptr, 16); }, "not chunked");
    refused([] { sc::checkLevel("s.h5:/levels/0", 0, {40, 30, 20}, Index3{8, 16, 16}, nullptr, 16); }, "chunk shape");
    refused([] { sc::checkLevel("s.h5:/levels/0", 0, {1 << 20, 1 << 20, 1}, Index3{1, 1, 1}, nullptr, 1); },
            "2^24 chunks");

    const std::uint64_t shape[] = {2, 2, 3, 2};
    sc::checkStatsShape("s.h5:/stats/0", shape, grid);
    const std::uint64_t wrong[] = {2, 2, 3};
    refused([&] { sc::checkStatsShape("s.h5:/stats/0", wrong, grid); }, "shape");

    const double inf = std::numeric_limits<double>::infinity();
    const std::vector<double> values{0.1, 0.7, inf, -inf, -1e300, 1e300, 5, 5};
    const std::vector<float> stats = sc::statsToFloat(values, "s.h5:/stats/0");
    CHECK(double(stats[0]) <= 0.1);
    CHECK(double(stats[1]) >= 0.7);
    CHECK(stats[2] == std::numeric_limits<float>::infinity()); // no finite voxel: skipped always
    CHECK(stats[3] == -std::numeric_limits<float>::infinity());
    CHECK(stats[4] == -std::numeric_limits<float>::infinity()); // beyond float: widened, not UB
    CHECK(stats[5] == std::numeric_limits<float>::infinity());
    CHECK(stats[6] == 5.0f);
    CHECK(stats[7] == 5.0f);
    refused([] { sc::statsToFloat(std::vector<double>{std::nan(""), 1}, "s.h5:/stats/0"); }, "NaN");
    refused([] { sc::statsToFloat(std::vector<double>{1, 0}, "s.h5:/stats/0"); }, "min");

    // statistics against the level's value_range: exactly its span, or [0, 0] where no chunk
    // holds a finite value
    sc::checkStatsRange("s.h5:/stats/0", std::vector<double>{0.5, 1, inf, -inf, 0.25, 0.75}, std::pair{0.25, 1.0}, "s.h5:/levels/0");
    sc::checkStatsRange("s.h5:/stats/0", std::vector<double>{inf, -inf, inf, -inf}, std::pair{0.0, 0.0}, "s.h5:/levels/0");
    refused([&] { sc::checkStatsRange("s.h5:/stats/0", std::vector<double>{inf, -inf, inf, -inf}, std::pair{0.0, 1.0}, "s.h5:/levels/0"); },
            "no chunk holds a finite value");
    refused([&] { sc::checkStatsRange("s.h5:/stats/0", std::vector<double>{0, 1e-3, 0, 1e-3}, std::pair{0.0, 1.0}, "s.h5:/levels/0"); },
            "s.h5:/levels/0 has value_range");
    sc::checkLevelGeometry("s.h5:/levels/1", {{20, 15, 10}, {2, 4, 1}, {10.5, 1, -0.75}}, {{40, 30, 20}, {1, 2, 0.5}, {10, 0, -1}});
    refused([] { sc::checkLevelGeometry("s.h5:/levels/1", {{20, 15, 10}, {1, 4, 1}, {10.5, 1, -0.75}}, {{40, 30, 20}, {1, 2, 0.5}, {10, 0, -1}}); },
            "spacing");
    refused([] { sc::checkLevelGeometry("s.h5:/levels/1", {{20, 15, 10}, {2, 4, 1}, {10, 1, -0.75}}, {{40, 30, 20}, {1, 2, 0.5}, {10, 0, -1}}); },
            "origin");
}

TEST_CASE("A store whose statistics are narrower than its data is refused where the data is read")
{
    //! Statistics narrower than the data would let empty-space skipping drop visible voxels:
    //! each chunk is checked against its own statistics as it is decoded (through the lock-free
    //! reads and H5Dread_chunk alike), the error names the statistics and the chunk, and chunks
    //! whose statistics hold read as before. Infinities and NaN are outside every statistic
    //! and never a disagreement.
    const fs::path dir = scratch("lying_stats");
    const MemoryVolume volume = patternVolume(DType::F32, {40, 20, 20}, true);
    BrickStoreOptions o;
    o.chunk = 16;
    const fs::path store = dir / "s.h5";
    writeBrickStore(volume, store.string(), o);
    { // chunk (1, 0, 0) of level 0 says its maximum is its minimum
        const hid_t file = H5Fopen(store.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
        REQUIRE(file >= 0);
        const hid_t dset = H5Dopen2(file, "/stats/0", H5P_DEFAULT);
        REQUIRE(dset >= 0);
        std::vector<double> stats(2 * 3 * 2 * 2); // (z, y, x, 2): 2 x 2 x 3 chunks
        REQUIRE(H5Dread(dset, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, stats.data()) >= 0);
        stats[2 * 1 + 1] = stats[2 * 1];
        REQUIRE(H5Dwrite(dset, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, stats.data()) >= 0);
        H5Dclose(dset);
        H5Fclose(file);
    }
    for (const bool locked : {false, true}) {
        CAPTURE(locked);
        OpenOptions options;
        options.chunkReads = locked ? ChunkReads::Locked : ChunkReads::Mapped;
        const auto opened = openStore(store.string(), options);
        const VolumeSource& level0 = *opened->levels[0];
        std::vector<float> first(std::size_t(16 * 20 * 20));
        level0.read({0, 0, 0}, {16, 20, 20}, first); // chunks x = 0 only: their statistics hold
        for (std::size_t i = 0; i < first.size(); ++i) {
            const std::size_t x = i % 16, yz = i / 16;
            const float want = volume.values()[yz * 40 + x];
            if (std::isfinite(want)) CHECK(first[i] == want);
        }
        std::vector<float> box(std::size_t(10 * 4 * 4));
        std::string message;
        try {
            level0.read({12, 2, 2}, {10, 4, 4}, box); // reaches into chunk x = 1
        } catch (const vx::InputError& e) {
            message = e.what();
        }
        CHECK(message.find(store.string() + ":/stats/0: statistics disagree with the data") == 0);
        CHECK(message.find("chunk at voxel (16, 0, 0)") != std::string::npos);
        CHECK(message.find('\n') == std::string::npos);
    }
}
