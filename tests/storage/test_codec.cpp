// Chunk codecs: shuffle layout, zstd and deflate decoding, filter pipelines and masks, the
// InputErrors corrupt chunks raise, and a cross-check against HDF5's own filter pipeline.
#include <doctest/doctest.h>

#include <hdf5.h>
#include <zlib.h>
#include <zstd.h>

#include <algorithm>
#include <array>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <tbb/parallel_for.h>

#include "pipeline/error.hpp"
#include "storage/codec.hpp"
#include "storage/hdf5_util.hpp"
#include "storage/volume.hpp"
#include "../scratch_dir.hpp"

namespace fs = std::filesystem;
using namespace vx::storage;

namespace {

using Bytes = std::vector<std::byte>;

fs::path scratch(const std::string& name)
{
    return vx::test::scratchDir(fs::path("storage_scratch") / name);
}

/// Bytes that compress but are not trivial: a smooth float field, as a volume would be.
Bytes floatField(std::size_t count)
{
    Bytes out(count * sizeof(float));
    for (std::size_t i = 0; i < count; ++i) {
        const float v = 100.0f + static_cast<float>(i % 97) * 0.25f + static_cast<float>(i / 4096);
        std::memcpy(out.data() + i * sizeof(float), &v, sizeof v);
    }
    return out;
}

Bytes counting(std::size_t n)
{
    Bytes out(n);
    for (std::size_t i = 0; i < n; ++i) {
        out[i] = static_cast<std::byte>((i * 7 + i / 251) & 0xff);
    }
    return out;
}

Bytes shuffled(const Bytes& in, std::size_t elementSize)
{
    Bytes out(in.size());
    shuffleBytes(in, elementSize, out);
    return out;
}

Bytes zstd(const Bytes& in, int level = 3)
{
    Bytes out;
    zstdCompress(in, level, out);
    return out;
}

/// A zstd frame that does not record its content size (the streaming API writes these).
Bytes zstdNoContentSize(const Bytes& in)
{
    ZSTD_CCtx* ctx = ZSTD_createCCtx();
    REQUIRE(ctx != nullptr);
    REQUIRE_FALSE(ZSTD_isError(ZSTD_CCtx_setParameter(ctx, ZSTD_c_contentSizeFlag, 0)));
    Bytes out(ZSTD_compressBound(in.size()));
    ZSTD_outBuffer o{out.data(), out.size(), 0};
    ZSTD_inBuffer i{in.data(), in.size(), 0};
    const std::size_t rc = ZSTD_compressStream2(ctx, &o, &i, ZSTD_e_end);
    ZSTD_freeCCtx(ctx);
    REQUIRE(rc == 0);
    out.resize(o.pos);
    REQUIRE(ZSTD_getFrameContentSize(out.data(), out.size()) == ZSTD_CONTENTSIZE_UNKNOWN);
    return out;
}

/// zlib format, as HDF5's deflate filter writes it.
Bytes deflate(const Bytes& in, int level = 6)
{
    uLongf n = compressBound(static_cast<uLong>(in.size()));
    Bytes out(n);
    REQUIRE(compress2(reinterpret_cast<Bytef*>(out.data()), &n, reinterpret_cast<const Bytef*>(in.data()),
                      static_cast<uLong>(in.size()), level) == Z_OK);
    out.resize(n);
    return out;
}

Bytes decode(const Bytes& raw, const std::vector<FilterStep>& pipeline, std::uint32_t mask, std::size_t elementSize,
             std::size_t expected)
{
    Bytes out;
    decodeChunk(raw, pipeline, mask, elementSize, expected, out);
    return out;
}

void checkCorrupt(const Bytes& raw, const std::vector<FilterStep>& pipeline, std::size_t expected)
{
    Bytes out;
    CHECK_THROWS_WITH_AS(decodeChunk(raw, pipeline, 0, 4, expected, out), doctest::Contains("corrupt chunk"),
                         vx::InputError);
}

const std::vector<FilterStep> kShuffleZstd{{kFilterShuffle, {4}}, {kFilterZstd, {3}}};
const std::vector<FilterStep> kShuffleDeflate{{kFilterShuffle, {4}}, {kFilterDeflate, {6}}};

} // namespace

TEST_CASE("Shuffle then unshuffle gives the bytes back for every element size and tail length")
{
    //! Element sizes 1, 2, 4, 8 (the unrolled ones) and 3, 16 (the generic loop), with sizes
    //! that are and are not a multiple of the element size, including empty and one-element.
    for (const std::size_t k : {1u, 2u, 3u, 4u, 8u, 16u}) {
        for (const std::size_t n : {0u, 1u, 7u, 8u, 64u, 1000u, 1003u, 4099u}) {
            CAPTURE(k);
            CAPTURE(n);
            const Bytes in = counting(n);
            const Bytes s = shuffled(in, k);
            Bytes back(n);
            unshuffleBytes(s, k, back);
            CHECK(back == in);
            if (k > 1 && n / k > 1) {
                CHECK(s != in);
            }
        }
    }
}

TEST_CASE("Shuffle lays bytes out as HDF5's filter 2 does, leaving a short tail in place")
{
    //! Three 4-byte elements a, b, c and a 2-byte tail t: a0 b0 c0 a1 b1 c1 a2 b2 c2 a3 b3 c3 t0 t1.
    auto b = [](int v) { return static_cast<std::byte>(v); };
    const Bytes in{b(0xa0), b(0xa1), b(0xa2), b(0xa3), b(0xb0), b(0xb1), b(0xb2),
                   b(0xb3), b(0xc0), b(0xc1), b(0xc2), b(0xc3), b(0xf0), b(0xf1)};
    const Bytes expected{b(0xa0), b(0xb0), b(0xc0), b(0xa1), b(0xb1), b(0xc1), b(0xa2),
                         b(0xb2), b(0xc2), b(0xa3), b(0xb3), b(0xc3), b(0xf0), b(0xf1)};
    CHECK(shuffled(in, 4) == expected);

    // Two-byte elements of a little-endian u16 ramp: all low bytes, then all high bytes.
    const std::array<std::uint16_t, 3> ramp{0x0201, 0x0403, 0x0605};
    Bytes rampBytes(sizeof ramp);
    std::memcpy(rampBytes.data(), ramp.data(), sizeof ramp);
    CHECK(shuffled(rampBytes, 2) == Bytes{b(1), b(3), b(5), b(2), b(4), b(6)});

    // One element only, or element size 1: HDF5 leaves the bytes alone.
    CHECK(shuffled(Bytes(in.begin(), in.begin() + 6), 4) == Bytes(in.begin(), in.begin() + 6));
    CHECK(shuffled(in, 1) == in);
}

TEST_CASE("zstd chunks round-trip through zstdCompress and decodeChunk")
{
    //! One 64^3 f32 chunk (1 MiB) at a few levels; the frame records its size; bad levels are rejected.
    const Bytes data = floatField(64 * 64 * 64);
    const std::vector<FilterStep> pipeline{{kFilterZstd, {3}}};
    for (const int level : {1, 3, 9, 19}) {
        const Bytes z = zstd(data, level);
        CHECK(z.size() < data.size());
        CHECK(ZSTD_getFrameContentSize(z.data(), z.size()) == data.size());
        CHECK(decode(z, pipeline, 0, 4, data.size()) == data);
    }
    // Decoding into a buffer that is reused, larger, or smaller than the chunk.
    Bytes out(3 * data.size());
    decodeChunk(zstd(data), pipeline, 0, 4, data.size(), out);
    CHECK(out == data);
    decodeChunk(zstd(Bytes(data.begin(), data.begin() + 4096)), pipeline, 0, 4, 4096, out);
    CHECK(out == Bytes(data.begin(), data.begin() + 4096));

    // Frames without a content size (zstd's streaming API) decode too.
    CHECK(decode(zstdNoContentSize(data), pipeline, 0, 4, data.size()) == data);

    Bytes z;
    CHECK_THROWS_AS(zstdCompress(data, 0, z), vx::InputError);
    CHECK_THROWS_AS(zstdCompress(data, 23, z), vx::InputError);
}

TEST_CASE("Deflate chunks as zlib's compress2 writes them decode")
{
    //! HDF5's filter 1 is zlib format (header + adler32), not raw deflate or gzip.
    const Bytes data = floatField(40000);
    const std::vector<FilterStep> pipeline{{kFilterDeflate, {6}}};
    for (const int level : {1, 6, 9}) {
        CHECK(decode(deflate(data, level), pipeline, 0, 4, data.size()) == data);
    }
    CHECK(decode(deflate(Bytes(5, std::byte{42})), pipeline, 0, 1, 5) == Bytes(5, std::byte{42}));
}

TEST_CASE("Shuffle+zstd and shuffle+deflate pipelines decode in reverse order")
{
    //! The pipeline lists filters in write order; decoding undoes zstd/deflate, then shuffle.
    for (const std::size_t count : {std::size_t{64 * 64 * 64}, std::size_t{1001}}) {
        const Bytes data = floatField(count);
        CHECK(decode(zstd(shuffled(data, 4)), kShuffleZstd, 0, 4, data.size()) == data);
        CHECK(decode(deflate(shuffled(data, 4)), kShuffleDeflate, 0, 4, data.size()) == data);
        // Shuffle's own cd_values[0] (HDF5 stores the type size there) wins over elementSize.
        CHECK(decode(zstd(shuffled(data, 4)), kShuffleZstd, 0, 2, data.size()) == data);
        // Without cd_values, elementSize is the unit.
        const std::vector<FilterStep> bare{{kFilterShuffle, {}}, {kFilterZstd, {}}};
        CHECK(decode(zstd(shuffled(data, 8)), bare, 0, 8, data.size()) == data);
    }
    // Two compressors: the inner result has no known size (zstd frame without one, then deflate).
    const Bytes data = floatField(5000);
    const std::vector<FilterStep> stacked{{kFilterShuffle, {4}}, {kFilterZstd, {3}}, {kFilterDeflate, {6}}};
    CHECK(decode(deflate(zstdNoContentSize(shuffled(data, 4))), stacked, 0, 4, data.size()) == data);
    CHECK(decode(deflate(zstd(shuffled(data, 4))), stacked, 0, 4, data.size()) == data);
    const std::vector<FilterStep> reversed{{kFilterDeflate, {6}}, {kFilterZstd, {3}}};
    CHECK(decode(zstdNoContentSize(deflate(data)), reversed, 0, 4, data.size()) == data);
    CHECK(decode(Bytes(data), {}, 0, 4, data.size()) == data);
}

TEST_CASE("Two compressors decode on a thread whose scratch buffers must first grow")
{
    //! Regression (found by tests/fuzz chunk_decode): the inner result's span took the scratch
    //! buffer's data() before decoding grew that buffer, so on a fresh thread (empty scratch)
    //! the next filter read freed or null memory. Each case runs on a new thread.
    const Bytes data = floatField(20000);
    const std::vector<FilterStep> zstdDeflate{{kFilterZstd, {3}}, {kFilterDeflate, {6}}};
    const std::vector<FilterStep> deflateZstd{{kFilterDeflate, {6}}, {kFilterZstd, {3}}};
    const std::vector<FilterStep> deflateDeflate{{kFilterDeflate, {1}}, {kFilterDeflate, {9}}};
    const std::vector<std::pair<Bytes, const std::vector<FilterStep>*>> cases{
        {deflate(zstd(data)), &zstdDeflate},
        {zstd(deflate(data)), &deflateZstd},
        {zstdNoContentSize(deflate(data)), &deflateZstd},
        {deflate(deflate(data, 1), 9), &deflateDeflate}};
    for (const auto& [raw, pipeline] : cases) {
        Bytes out;
        std::thread t([&] { decodeChunk(raw, *pipeline, 0, 4, data.size(), out); });
        t.join();
        CHECK(out == data);
    }
}

TEST_CASE("Filters whose bit is set in the chunk's filter mask are skipped")
{
    //! HDF5 sets bit i when filter i was not applied to that chunk (an optional filter that
    //! failed or was unavailable, or a direct chunk write that said so).
    const Bytes data = floatField(3000);
    CHECK(decode(shuffled(data, 4), kShuffleZstd, 0b10, 4, data.size()) == data);
    CHECK(decode(zstd(data), kShuffleZstd, 0b01, 4, data.size()) == data);
    CHECK(decode(data, kShuffleZstd, 0b11, 4, data.size()) == data);
    CHECK(decode(data, kShuffleDeflate, 0xffffffffu, 4, data.size()) == data);
    // Bits beyond the pipeline's length change nothing.
    CHECK(decode(zstd(shuffled(data, 4)), kShuffleZstd, 0b100, 4, data.size()) == data);
}

TEST_CASE("Corrupt chunks throw an InputError that says corrupt")
{
    //! Flipped bytes, truncation, trailing garbage and a wrong expected size, for each codec.
    const Bytes data = floatField(20000);
    const std::size_t n = data.size();
    const std::vector<FilterStep> zstdOnly{{kFilterZstd, {3}}};
    const std::vector<FilterStep> deflateOnly{{kFilterDeflate, {6}}};

    const Bytes z = zstd(data);
    Bytes badMagic = z;
    badMagic[0] ^= std::byte{0xff};
    checkCorrupt(badMagic, zstdOnly, n);
    Bytes badBlockHeader = z;
    badBlockHeader[z.size() / 2] ^= std::byte{0xff};
    badBlockHeader[z.size() / 2 + 1] ^= std::byte{0xff};
    badBlockHeader[6] ^= std::byte{0x5a}; // the frame header: content size or window
    checkCorrupt(badBlockHeader, zstdOnly, n);
    checkCorrupt(Bytes(z.begin(), z.end() - 10), zstdOnly, n);
    checkCorrupt(Bytes(z.begin(), z.begin() + 3), zstdOnly, n);
    checkCorrupt(Bytes{}, zstdOnly, n);
    Bytes trailing = z;
    trailing.insert(trailing.end(), 16, std::byte{0x77});
    checkCorrupt(trailing, zstdOnly, n);
    checkCorrupt(z, zstdOnly, n + 4);
    checkCorrupt(z, zstdOnly, n - 4);
    checkCorrupt(zstdNoContentSize(data), zstdOnly, n + 4);
    checkCorrupt(zstdNoContentSize(data), zstdOnly, n - 4);
    checkCorrupt(zstd(shuffled(data, 4)), kShuffleZstd, n + 4);

    const Bytes d = deflate(data);
    Bytes flipped = d;
    flipped[d.size() / 2] ^= std::byte{0x10}; // adler32 (or the block structure) catches it
    checkCorrupt(flipped, deflateOnly, n);
    Bytes badHeader = d;
    badHeader[0] = std::byte{0x00};
    checkCorrupt(badHeader, deflateOnly, n);
    checkCorrupt(Bytes(d.begin(), d.end() - 5), deflateOnly, n);
    checkCorrupt(Bytes(d.begin(), d.begin() + 1), deflateOnly, n);
    checkCorrupt(d, deflateOnly, n + 4);
    checkCorrupt(d, deflateOnly, n - 4);
    checkCorrupt(deflate(shuffled(data, 4)), kShuffleDeflate, n - 4);

    // No filters left to undo: the raw chunk must be the chunk.
    checkCorrupt(data, {}, n + 1);
    checkCorrupt(data, kShuffleZstd, n); // plain bytes where a zstd frame should be
    Bytes out;
    CHECK_THROWS_WITH_AS(decodeChunk(data, kShuffleZstd, 0b11, 4, n + 1, out), doctest::Contains("corrupt"),
                         vx::InputError);
    CHECK_THROWS_WITH_AS(decodeChunk(data, kShuffleZstd, 0b10, 4, n + 1, out), doctest::Contains("corrupt"),
                         vx::InputError);
}

TEST_CASE("canDecode accepts pipelines made only of zstd, deflate, shuffle and fletcher32")
{
    //! Anything else (blosc 32001, szip 4, lz4 32004) goes to HDF5's own reads.
    CHECK(canDecode({}));
    CHECK(canDecode(kShuffleZstd));
    CHECK(canDecode(kShuffleDeflate));
    CHECK(canDecode(std::vector<FilterStep>{{kFilterZstd, {}}}));
    CHECK_FALSE(canDecode(std::vector<FilterStep>{{32001, {2, 2, 4, 0, 5, 1, 1}}}));
    CHECK_FALSE(canDecode(std::vector<FilterStep>{{4, {141, 32}}}));
    CHECK(canDecode(std::vector<FilterStep>{{kFilterShuffle, {4}}, {kFilterDeflate, {4}}, {kFilterFletcher32, {}}}));
    CHECK_FALSE(canDecode(std::vector<FilterStep>{{32004, {}}}));
    CHECK_FALSE(canDecode(std::vector<FilterStep>(33, FilterStep{kFilterShuffle, {4}})));
}

TEST_CASE("decodeChunk is safe to call from many threads at once")
{
    //! Contexts and scratch buffers are per thread; parallel decode tasks must not share them.
    const Bytes a = floatField(64 * 64 * 64);
    const Bytes b = counting(300000);
    const Bytes za = zstd(shuffled(a, 4));
    const Bytes db = deflate(shuffled(b, 2));
    std::vector<int> ok(64, 0);
    tbb::parallel_for(0, 64, [&](int i) {
        Bytes out;
        if (i % 2 == 0) {
            decodeChunk(za, kShuffleZstd, 0, 4, a.size(), out);
            ok[static_cast<std::size_t>(i)] = out == a;
        } else {
            decodeChunk(db, std::vector<FilterStep>{{kFilterShuffle, {2}}, {kFilterDeflate, {6}}}, 0, 2, b.size(), out);
            ok[static_cast<std::size_t>(i)] = out == b;
        }
    });
    CHECK(std::count(ok.begin(), ok.end(), 1) == 64);
}

TEST_CASE("decodeChunk gives what H5Dread gives for chunks HDF5 wrote with shuffle and deflate")
{
    //! Raw chunks from H5Dread_chunk, edge chunks included, and a direct chunk write whose
    //! mask says deflate was skipped: HDF5 and decodeChunk agree byte for byte.
    const fs::path file = scratch("codec_hdf5") / "shuffle_deflate.h5";
    const std::array<hsize_t, 3> dims{20, 17, 13}; // (z, y, x)
    const std::array<hsize_t, 3> chunk{8, 8, 8};
    const std::size_t chunkBytes = 8 * 8 * 8 * sizeof(float);
    std::vector<float> values(dims[0] * dims[1] * dims[2]);
    for (std::size_t i = 0; i < values.size(); ++i) {
        values[i] = static_cast<float>(i % 13) * 1.5f - static_cast<float>(i / 221) * 0.125f;
    }

    using vx::storage::h5::Id;
    struct RawChunk {
        std::array<hsize_t, 3> offset;
        Bytes bytes;
        std::uint32_t mask = 0;
    };
    std::vector<RawChunk> raws;
    std::vector<float> whole(values.size());
    std::vector<FilterStep> pipeline;
    {
        const vx::storage::h5::Lock lock;
        Id f(H5Fcreate(file.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT));
        REQUIRE(f);
        Id dcpl(H5Pcreate(H5P_DATASET_CREATE));
        REQUIRE(H5Pset_chunk(dcpl.get(), 3, chunk.data()) >= 0);
        REQUIRE(H5Pset_shuffle(dcpl.get()) >= 0);
        REQUIRE(H5Pset_deflate(dcpl.get(), 5) >= 0);
        Id space(H5Screate_simple(3, dims.data(), nullptr));
        Id dset(H5Dcreate2(f.get(), "/v", H5T_IEEE_F32LE, space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT));
        REQUIRE(dset);
        REQUIRE(H5Dwrite(dset.get(), H5T_NATIVE_FLOAT, H5S_ALL, H5S_ALL, H5P_DEFAULT, values.data()) >= 0);

        // Replace chunk (8, 8, 8) by a direct write of shuffled, not deflated, bytes.
        std::vector<float> block(8 * 8 * 8);
        for (std::size_t i = 0; i < block.size(); ++i) {
            block[i] = 1000.0f + static_cast<float>(i);
        }
        Bytes blockBytes(chunkBytes);
        std::memcpy(blockBytes.data(), block.data(), chunkBytes);
        const Bytes direct = shuffled(blockBytes, 4);
        const std::array<hsize_t, 3> directAt{8, 8, 8};
        REQUIRE(H5Dwrite_chunk(dset.get(), H5P_DEFAULT, 0b10, directAt.data(), direct.size(), direct.data()) >= 0);
    }
    {
        // Reopened: HDF5 1.10.8 keeps the old filter mask of a chunk it has cached, so reading
        // a chunk just replaced by H5Dwrite_chunk in the same open file would inflate it.
        const vx::storage::h5::Lock lock;
        Id f(H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
        REQUIRE(f);
        Id dset(H5Dopen2(f.get(), "/v", H5P_DEFAULT));
        REQUIRE(dset);
        REQUIRE(H5Dread(dset.get(), H5T_NATIVE_FLOAT, H5S_ALL, H5S_ALL, H5P_DEFAULT, whole.data()) >= 0);

        Id created(H5Dget_create_plist(dset.get()));
        const int nfilters = H5Pget_nfilters(created.get());
        for (int i = 0; i < nfilters; ++i) {
            unsigned flags = 0;
            std::size_t nvalues = 8;
            std::array<unsigned, 8> cd{};
            unsigned config = 0;
            const H5Z_filter_t id = H5Pget_filter2(created.get(), static_cast<unsigned>(i), &flags, &nvalues,
                                                   cd.data(), 0, nullptr, &config);
            REQUIRE(id >= 0);
            pipeline.push_back({static_cast<unsigned>(id), std::vector<unsigned>(cd.begin(), cd.begin() + nvalues)});
        }

        for (hsize_t z = 0; z < dims[0]; z += chunk[0]) {
            for (hsize_t y = 0; y < dims[1]; y += chunk[1]) {
                for (hsize_t x = 0; x < dims[2]; x += chunk[2]) {
                    RawChunk rc{{z, y, x}, {}, 0};
                    hsize_t size = 0;
                    REQUIRE(H5Dget_chunk_storage_size(dset.get(), rc.offset.data(), &size) >= 0);
                    rc.bytes.resize(size);
                    REQUIRE(H5Dread_chunk(dset.get(), H5P_DEFAULT, rc.offset.data(), &rc.mask, rc.bytes.data()) >= 0);
                    raws.push_back(std::move(rc));
                }
            }
        }
    }
    REQUIRE(pipeline.size() == 2);
    CHECK(pipeline[0].id == kFilterShuffle);
    CHECK(pipeline[1].id == kFilterDeflate);
    REQUIRE(canDecode(pipeline));
    REQUIRE(raws.size() == 3 * 3 * 2);

    int skipped = 0;
    for (const RawChunk& rc : raws) {
        CAPTURE(rc.offset[0]);
        CAPTURE(rc.offset[1]);
        CAPTURE(rc.offset[2]);
        skipped += rc.mask == 0b10;
        Bytes out;
        decodeChunk(rc.bytes, pipeline, rc.mask, sizeof(float), chunkBytes, out);
        REQUIRE(out.size() == chunkBytes);
        bool same = true;
        for (hsize_t z = 0; z < chunk[0] && rc.offset[0] + z < dims[0]; ++z) {
            for (hsize_t y = 0; y < chunk[1] && rc.offset[1] + y < dims[1]; ++y) {
                for (hsize_t x = 0; x < chunk[2] && rc.offset[2] + x < dims[2]; ++x) {
                    float got = 0;
                    std::memcpy(&got, out.data() + ((z * 8 + y) * 8 + x) * sizeof(float), sizeof got);
                    const std::size_t at = ((rc.offset[0] + z) * dims[1] + rc.offset[1] + y) * dims[2] + rc.offset[2] + x;
                    same = same && got == whole[at];
                }
            }
        }
        CHECK(same);
    }
    CHECK(skipped == 1);
    CHECK(whole[(8 * dims[1] + 8) * dims[2] + 8] == 1000.0f);
}

TEST_CASE("fletcher32 chunks HDF5 wrote decode as H5Dread reads them, and a flipped byte fails the checksum")
{
    //! Shuffle + deflate + fletcher32 (h5py's order) and fletcher32 alone on odd-sized u8
    //! chunks (the checksum's odd last byte): voxstream's decoder reads them (no HDF5 filter
    //! call, so no output HDF5 does not bound), agrees with H5Dread, and refuses a chunk
    //! whose checksum does not match unless the chunk's mask says fletcher32 was skipped.
    const fs::path dir = scratch("codec_fletcher32");
    const std::array<hsize_t, 3> dims{9, 10, 11}; // (z, y, x)
    const std::array<hsize_t, 3> chunk{3, 5, 7};  // 105 bytes of u8: odd
    std::vector<std::uint8_t> values(dims[0] * dims[1] * dims[2]);
    for (std::size_t i = 0; i < values.size(); ++i) values[i] = static_cast<std::uint8_t>((i * 37) % 251);
    for (const bool compressed : {true, false}) {
        CAPTURE(compressed);
        const fs::path file = dir / (compressed ? "deflate.h5" : "plain.h5");
        using vx::storage::h5::Id;
        haddr_t firstChunk = 0;
        {
            const vx::storage::h5::Lock lock;
            Id f(H5Fcreate(file.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT));
            Id dcpl(H5Pcreate(H5P_DATASET_CREATE));
            REQUIRE(H5Pset_chunk(dcpl.get(), 3, chunk.data()) >= 0);
            if (compressed) {
                REQUIRE(H5Pset_shuffle(dcpl.get()) >= 0);
                REQUIRE(H5Pset_deflate(dcpl.get(), 4) >= 0);
            }
            REQUIRE(H5Pset_fletcher32(dcpl.get()) >= 0);
            Id space(H5Screate_simple(3, dims.data(), nullptr));
            Id dset(H5Dcreate2(f.get(), "/v", H5T_STD_U8LE, space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT));
            REQUIRE(H5Dwrite(dset.get(), H5T_NATIVE_UINT8, H5S_ALL, H5S_ALL, H5P_DEFAULT, values.data()) >= 0);
            Id fspace(H5Dget_space(dset.get()));
            std::array<hsize_t, 3> offset{};
            unsigned mask = 0;
            hsize_t size = 0;
            REQUIRE(H5Dget_chunk_info(dset.get(), fspace.get(), 0, offset.data(), &mask, &firstChunk, &size) >= 0);
        }
        {
            const auto v = openVolume(file.string() + ":/v");
            CHECK(v->info().readPath.rfind("chunks decoded by voxstream", 0) == 0);
            std::vector<float> got(values.size());
            v->read({0, 0, 0}, {11, 10, 9}, got);
            std::size_t wrong = 0;
            for (std::size_t i = 0; i < values.size(); ++i) wrong += got[i] != float(values[i]);
            CHECK(wrong == 0);
        }
        {
            std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
            f.seekg(std::streamoff(firstChunk + 2));
            char c = 0;
            f.get(c);
            f.seekp(std::streamoff(firstChunk + 2));
            f.put(char(c ^ 0x10));
        }
        const auto v = openVolume(file.string() + ":/v");
        std::vector<float> got(3 * 5 * 7);
        try {
            v->read({0, 0, 0}, {7, 5, 3}, got);
            FAIL("a chunk whose checksum does not match was read");
        } catch (const vx::InputError& e) {
            CHECK(std::string(e.what()).find("fletcher32") != std::string::npos);
        }
    }
}

TEST_CASE("fletcher32 is HDF5's: known sums, odd lengths, and the byte-swapped legacy form accepted")
{
    //! Values from HDF5's own definition (16-bit big-endian words; an odd last byte is a
    //! word's high half): "abcde" pads as 0x6162 0x6364 0x6500.
    const auto sum = [](std::string_view text) {
        return fletcher32(std::span<const std::byte>(reinterpret_cast<const std::byte*>(text.data()), text.size()));
    };
    CHECK(sum("") == 0u);
    CHECK(sum("ab") == ((0x6162u << 16) | 0x6162u));
    const std::uint32_t s1 = (0x6162u + 0x6364u + 0x6500u) % 0xffffu;
    const std::uint32_t s2 = (0x6162u + (0x6162u + 0x6364u) + (0x6162u + 0x6364u + 0x6500u)) % 0xffffu;
    CHECK(sum("abcde") == ((s2 << 16) | s1));
    // A chunk as the filter lays it out: data, then the sum little-endian; and with the
    // sum's bytes swapped pairwise, as HDF5 1.6 wrote it.
    const std::string data = "voxstream checks chunks";
    const std::uint32_t s = sum(data);
    for (const std::uint32_t stored : {s, (s & 0x00ff00ffu) << 8 | (s >> 8 & 0x00ff00ffu)}) {
        Bytes chunkBytes(data.size() + 4);
        std::memcpy(chunkBytes.data(), data.data(), data.size());
        for (int i = 0; i < 4; ++i) chunkBytes[data.size() + std::size_t(i)] = std::byte((stored >> (8 * i)) & 0xff);
        Bytes out;
        decodeChunk(chunkBytes, std::vector<FilterStep>{{kFilterFletcher32, {}}}, 0, 1, data.size(), out);
        CHECK(std::string(reinterpret_cast<const char*>(out.data()), out.size()) == data);
    }
    Bytes bad(data.size() + 4);
    std::memcpy(bad.data(), data.data(), data.size());
    Bytes out;
    CHECK_THROWS_AS(decodeChunk(bad, std::vector<FilterStep>{{kFilterFletcher32, {}}}, 0, 1, data.size(), out), vx::InputError);
    // masked off: taken as it is
    decodeChunk(std::span<const std::byte>(bad.data(), data.size()), std::vector<FilterStep>{{kFilterFletcher32, {}}}, 1, 1,
                data.size(), out);
    CHECK(out.size() == data.size());
}
