#include <doctest/doctest.h>

#include <atomic>
#include <chrono>
#include <cstdint>
#include <stdexcept>
#include <thread>
#include <vector>

#include "storage/chunk_cache.hpp"

using vx::storage::ChunkCache;

namespace {

ChunkCache::Ptr bytes(std::size_t n, std::byte fill = std::byte{1})
{
    return std::make_shared<const ChunkCache::Bytes>(n, fill);
}

} // namespace

TEST_CASE("the chunk cache keeps at most its capacity and evicts the least recently used")
{
    //! The byte bound is what --memory relies on; LRU keeps the chunks neighbouring bricks share.
    ChunkCache cache(300);
    int loads = 0;
    const auto load = [&] {
        ++loads;
        return bytes(100);
    };
    cache.get(1, load);
    cache.get(2, load);
    cache.get(3, load);
    CHECK(cache.bytes() == 300);
    cache.get(1, load); // 1 is now the most recent
    cache.get(4, load); // evicts 2
    CHECK(cache.bytes() <= 300);
    CHECK(loads == 4);
    cache.get(1, load);
    CHECK(loads == 4);
    cache.get(2, load);
    CHECK(loads == 5);
    const auto c = cache.counters();
    CHECK(c.misses == 5);
    CHECK(c.evictions >= 2);
}

TEST_CASE("a chunk wanted by many tasks at once is decoded once")
{
    //! Bricks overlapping one chunk (aprons) must not decode it once each.
    ChunkCache cache(1 << 20);
    std::atomic<int> loads{0};
    std::vector<std::thread> threads;
    std::vector<ChunkCache::Ptr> got(8);
    for (int i = 0; i < 8; ++i)
        threads.emplace_back([&, i] {
            got[std::size_t(i)] = cache.get(7, [&] {
                ++loads;
                std::this_thread::sleep_for(std::chrono::milliseconds(50));
                return bytes(64);
            });
        });
    for (auto& t : threads) t.join();
    CHECK(loads.load() == 1);
    for (const auto& g : got) CHECK(g == got[0]);
}

TEST_CASE("a chunk another caller is decoding can be left for later instead of waited for")
{
    //! A brick's read does its other chunks first rather than blocking a thread on a chunk its
    //! neighbour is decoding; once decoded, the chunk is a hit, never a second decode.
    ChunkCache cache(1 << 20);
    std::atomic<bool> started{false}, finish{false};
    std::atomic<int> loads{0};
    std::thread loader([&] {
        cache.get(9, [&] {
            ++loads;
            started = true;
            while (!finish) std::this_thread::yield();
            return bytes(64, std::byte{4});
        });
    });
    while (!started) std::this_thread::yield();
    const auto never = [&]() -> ChunkCache::Ptr {
        ++loads;
        return bytes(64);
    };
    CHECK(cache.getUnlessLoading(9, never) == nullptr); // being decoded: not waited for
    const ChunkCache::Ptr other = cache.getUnlessLoading(10, [] { return bytes(32); });
    REQUIRE(other != nullptr); // nobody decodes 10: decoded here
    CHECK(other->size() == 32);
    finish = true;
    loader.join();
    const ChunkCache::Ptr later = cache.getUnlessLoading(9, never);
    REQUIRE(later != nullptr);
    CHECK(later->front() == std::byte{4});
    CHECK(loads.load() == 1);
}

TEST_CASE("a failing load reaches every waiting caller and caches nothing")
{
    //! A corrupt chunk is an error for each brick that needs it, and a retry decodes again.
    ChunkCache cache(1 << 20);
    CHECK_THROWS_WITH(cache.get(5, []() -> ChunkCache::Ptr { throw std::runtime_error("corrupt chunk"); }), "corrupt chunk");
    CHECK(cache.bytes() == 0);
    int loads = 0;
    cache.get(5, [&] {
        ++loads;
        return bytes(10);
    });
    CHECK(loads == 1);
}

TEST_CASE("evicted buffers nobody holds are recycled for the next decode")
{
    //! Reuse spares zero-filling and fresh pages; a buffer still being read is never reused.
    ChunkCache cache(100);
    ChunkCache::Ptr held = cache.get(1, [] { return bytes(100); });
    cache.get(2, [] { return bytes(100); }); // evicts 1, but `held` still reads it
    const auto fresh = cache.recycled();
    CHECK(fresh->empty());
    cache.get(3, [] { return bytes(100); }); // evicts 2, which nobody holds
    const auto reused = cache.recycled();
    CHECK(reused->size() == 100);
    CHECK(held->size() == 100);
}

TEST_CASE("decoded-chunk buffers come back for the next chunk of their size")
{
    //! A first frame out of core decodes every chunk into a new buffer: freed ones are reused
    //! (no fresh pages), large ones are carved from huge-page blocks, none is zero-filled.
    const std::size_t mib = std::size_t(1) << 20;
    const std::byte* first = nullptr;
    {
        ChunkCache::Bytes a(mib);
        REQUIRE(a.size() == mib);
        a[0] = std::byte{7};
        a[mib - 1] = std::byte{9};
        first = a.data();
        CHECK(reinterpret_cast<std::uintptr_t>(first) % 64 == 0);
        ChunkCache::Bytes b(mib); // a second live buffer is another one
        CHECK(b.data() != first);
        CHECK((b.data() + mib <= first || first + mib <= b.data()));
    }
    ChunkCache::Bytes c;
    c.resize(mib); // the freed buffer, as it was left (resize writes nothing)
    CHECK(c.data() == first); // the last freed (a) first
    std::vector<ChunkCache::Bytes> many;
    for (int i = 0; i < 80; ++i) many.emplace_back(mib + 4096, std::byte{3}); // more than one 64 MiB block
    for (const auto& m : many) CHECK((m.front() == std::byte{3} && m.back() == std::byte{3}));
    ChunkCache::Bytes small(1000, std::byte{5}); // small ones from the system allocator
    CHECK(small[999] == std::byte{5});
}
