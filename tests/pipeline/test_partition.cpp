#include <doctest/doctest.h>

#include <vector>

#include "pipeline/partition.hpp"

using vx::pipeline::Key;
using vx::pipeline::KeyPartition;

TEST_CASE("every key has exactly one owner and localIndex inverts keyAt")
{
    //! The reduce side relies on a bijection between keys and (rank, local index).
    for (auto kind : {KeyPartition::Kind::RoundRobin, KeyPartition::Kind::Tiles})
        for (int ranks : {1, 2, 3, 4}) {
            const KeyPartition p(37, 23, ranks, kind, 8);
            std::vector<int> seen(37 * 23, 0);
            std::uint64_t total = 0;
            for (int r = 0; r < ranks; ++r) {
                total += p.ownedCount(r);
                for (std::uint32_t i = 0; i < p.ownedCount(r); ++i) {
                    const Key k = p.keyAt(r, i);
                    REQUIRE(k < 37u * 23u);
                    CHECK(p.owner(k) == r);
                    CHECK(p.localIndex(k) == i);
                    ++seen[k];
                }
            }
            CHECK(total == 37u * 23u);
            for (int s : seen) CHECK(s == 1);
        }
}

TEST_CASE("round-robin deals neighbouring keys to different ranks and tiles keep them together")
{
    //! The two partitions differ in the way the paper and the tile option describe.
    const KeyPartition rr(64, 64, 4);
    CHECK(rr.owner(0) != rr.owner(1));
    const KeyPartition tiles(64, 64, 4, KeyPartition::Kind::Tiles, 16);
    CHECK(tiles.owner(0) == tiles.owner(15));
    CHECK(tiles.owner(0) == tiles.owner(15 * 64));
    CHECK(tiles.owner(0) != tiles.owner(16));
}

TEST_CASE("a partition without ranks or keys is refused")
{
    //! Bad configuration fails loudly instead of dividing by zero.
    CHECK_THROWS(KeyPartition(4, 4, 0));
    CHECK_THROWS(KeyPartition(0, 4, 1));
}
