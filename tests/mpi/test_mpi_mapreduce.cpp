// MPI tests of the MapReduce library through MpiTransport, run by CTest under mpirun at
// 1..4 ranks. Own main: MpiTransport owns MPI_Init (on its MPI thread), so doctest's MPI
// extension, which calls MPI_Init itself, does not fit.
#define DOCTEST_CONFIG_IMPLEMENT
#include <doctest/doctest.h>

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <random>
#include <span>
#include <vector>

#include "pipeline/mapreduce.hpp"
#include "pipeline/mpi_transport.hpp"

namespace pl = vx::pipeline;

namespace {

pl::MpiTransport* g_transport = nullptr;

/// A histogram of byte values: chunks are dealt to ranks round-robin, as bricks are.
struct ByteChunks {
    struct Item {
        int index = 0;
    };
    struct Slot {
        std::vector<std::uint8_t> bytes;
    };
    int chunks = 0, next_ = 0, rank = 0, ranks = 1;
    std::size_t bytesPerChunk = 2048;
    bool next(Item& item)
    {
        while (next_ < chunks && next_ % ranks != rank) ++next_;
        if (next_ >= chunks) return false;
        item.index = next_++;
        return true;
    }
    void load(const Item& item, Slot& slot) { slot.bytes = chunkBytes(item.index, bytesPerChunk); }
    static std::vector<std::uint8_t> chunkBytes(int index, std::size_t n)
    {
        std::mt19937 rng(std::uint32_t(index) * 7919u + 1u);
        std::vector<std::uint8_t> v(n);
        for (auto& b : v) b = std::uint8_t(rng() % 251u);
        return v;
    }
};

struct Count {
    std::uint32_t key;
    std::uint32_t n;
};

struct HistogramMapper {
    using Value = Count;
    std::size_t maxValues(const ByteChunks::Item&) const { return 256; }
    void map(const ByteChunks::Item&, const ByteChunks::Slot& slot, pl::Emitter<Count>& out)
    {
        std::uint32_t local[256] = {};
        for (std::uint8_t b : slot.bytes) ++local[b];
        for (std::uint32_t k = 0; k < 256; ++k)
            if (local[k]) out.emit(Count{k, local[k]});
    }
};

struct SumReducer {
    using Result = std::uint64_t;
    Result identity() const { return 0; }
    void reduce(pl::Key, std::span<Count> values, Result& out) const
    {
        for (const Count& c : values) out += c.n;
    }
};

std::vector<std::uint64_t> expectedHistogram(int chunks, std::size_t bytesPerChunk)
{
    std::vector<std::uint64_t> h(256, 0);
    for (int i = 0; i < chunks; ++i)
        for (std::uint8_t b : ByteChunks::chunkBytes(i, bytesPerChunk)) ++h[b];
    return h;
}

/// Every rank's owned results, reassembled by key on rank 0 (empty elsewhere).
std::vector<std::uint64_t> gatherByKey(const pl::KeyPartition& partition, const std::vector<std::uint64_t>& mine)
{
    const auto parts = g_transport->gather(std::as_bytes(std::span(mine)));
    if (g_transport->rank() != 0) return {};
    std::vector<std::uint64_t> all(std::size_t(partition.numKeys()), ~0ull);
    for (std::size_t r = 0; r < parts.size(); ++r) {
        const std::size_t n = parts[r].size() / sizeof(std::uint64_t);
        REQUIRE(n == partition.ownedCount(int(r)));
        for (std::size_t i = 0; i < n; ++i) {
            std::uint64_t v;
            std::memcpy(&v, parts[r].data() + i * sizeof v, sizeof v);
            all[partition.keyAt(int(r), std::uint32_t(i))] = v;
        }
    }
    return all;
}

} // namespace

TEST_CASE("the histogram MapReduce is exact at any rank count, both partitions, small and large batches")
{
    //! The non-rendering MapReduce gives identical results at 1..4 ranks: batches cross ranks.
    pl::MpiTransport& t = *g_transport;
    const int chunks = 64;
    const auto expected = expectedHistogram(chunks, 2048);
    for (const auto kind : {pl::KeyPartition::Kind::RoundRobin, pl::KeyPartition::Kind::Tiles})
        for (const std::size_t batch : {std::size_t(64), std::size_t(1) << 20}) {
            const pl::KeyPartition partition(256, 1, t.size(), kind, 16);
            pl::MapReduce<ByteChunks, HistogramMapper, SumReducer> mr({4, 2, batch}, partition, t);
            // Several runs on one MapReduce: exchanges (epochs) follow each other like frames.
            for (int frame = 0; frame < 3; ++frame) {
                ByteChunks source;
                source.chunks = chunks;
                source.rank = t.rank();
                source.ranks = t.size();
                HistogramMapper mapper;
                const auto& out = mr.run(source, mapper, SumReducer{});
                CHECK(out.stats.valuesEmitted == out.stats.valuesKept + out.stats.valuesSent);
                if (t.size() > 1 && batch == 64) CHECK(out.stats.batchesSent > 0);
                const auto all = gatherByKey(partition, out.results);
                if (t.rank() == 0)
                    for (int k = 0; k < 256; ++k) REQUIRE(all[std::size_t(k)] == expected[std::size_t(k)]);
            }
        }
}

TEST_CASE("ranks with no chunks still take part in the exchange")
{
    //! Fewer items than ranks: idle ranks send only their end of stream.
    pl::MpiTransport& t = *g_transport;
    const pl::KeyPartition partition(256, 1, t.size());
    pl::MapReduce<ByteChunks, HistogramMapper, SumReducer> mr({2, 1, 1 << 20}, partition, t);
    ByteChunks source;
    source.chunks = 1;
    source.rank = t.rank();
    source.ranks = t.size();
    HistogramMapper mapper;
    const auto& out = mr.run(source, mapper, SumReducer{});
    const auto all = gatherByKey(partition, out.results);
    const auto expected = expectedHistogram(1, 2048);
    if (t.rank() == 0)
        for (int k = 0; k < 256; ++k) CHECK(all[std::size_t(k)] == expected[std::size_t(k)]);
}

TEST_CASE("gather and allGather return every rank's bytes, empty parts included")
{
    //! The collectives rendering uses to stitch the image and merge the stats.
    pl::MpiTransport& t = *g_transport;
    std::vector<std::byte> mine(std::size_t(t.rank() % 2 == 0 ? 3 * t.rank() + 1 : 0), std::byte(t.rank()));
    const auto everyone = t.allGather(mine);
    REQUIRE(everyone.size() == std::size_t(t.size()));
    for (int r = 0; r < t.size(); ++r) {
        CHECK(everyone[std::size_t(r)].size() == std::size_t(r % 2 == 0 ? 3 * r + 1 : 0));
        for (std::byte b : everyone[std::size_t(r)]) CHECK(b == std::byte(r));
    }
    const auto root = t.gather(mine);
    CHECK(root.size() == (t.rank() == 0 ? std::size_t(t.size()) : 0u));
    if (t.rank() == 0) CHECK(root == everyone);
    t.barrier();
}

int main(int argc, char** argv)
{
    pl::MpiTransport transport;
    g_transport = &transport;
    doctest::Context context(argc, argv);
    const int failed = context.run() != 0 ? 1 : 0;
    // Every rank returns non-zero if any rank failed.
    const auto all = transport.allGather(std::as_bytes(std::span(&failed, 1)));
    int any = 0;
    for (const auto& part : all) {
        int f = 0;
        std::memcpy(&f, part.data(), sizeof f);
        any |= f;
    }
    if (any && transport.rank() == 0) std::fprintf(stderr, "test_mpi_mapreduce: a rank failed (of %d)\n", transport.size());
    return any;
}
