#include <doctest/doctest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <mutex>
#include <string>
#include <cstdint>
#include <random>
#include <span>
#include <stdexcept>
#include <thread>
#include <vector>

#include "pipeline/mapreduce.hpp"

namespace pl = vx::pipeline;

namespace {

/// A MapReduce that is not rendering: a histogram of byte values over many chunks.
struct ByteChunks {
    struct Item {
        int index = 0;
    };
    struct Slot {
        std::vector<std::uint8_t> bytes;
    };
    int chunks = 0;
    int next_ = 0;
    std::size_t bytesPerChunk = 4096;
    std::atomic<int> inFlight{0};
    std::atomic<int> peak{0};
    int loadDelayUs = 0;

    bool next(Item& item)
    {
        if (next_ == chunks) return false;
        item.index = next_++;
        return true;
    }
    void load(const Item& item, Slot& slot)
    {
        const int now = ++inFlight;
        int p = peak.load();
        while (now > p && !peak.compare_exchange_weak(p, now)) {}
        slot.bytes = chunkBytes(item.index, bytesPerChunk);
        if (loadDelayUs) std::this_thread::sleep_for(std::chrono::microseconds(loadDelayUs));
    }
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
    ByteChunks* source = nullptr;
    int mapDelayUs = 0;
    std::size_t maxValues(const ByteChunks::Item&) const { return 256; }
    void map(const ByteChunks::Item&, const ByteChunks::Slot& slot, pl::Emitter<Count>& out)
    {
        std::uint32_t local[256] = {};
        for (std::uint8_t b : slot.bytes) ++local[b];
        for (std::uint32_t k = 0; k < 256; ++k)
            if (local[k]) out.emit(Count{k, local[k]});
        if (mapDelayUs) std::this_thread::sleep_for(std::chrono::microseconds(mapDelayUs));
        --source->inFlight; // the slot's map output is done; partition returns it next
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

} // namespace

TEST_CASE("a histogram runs through the same MapReduce library as rendering")
{
    //! pipeline/ is generic: a non-rendering Mapper/Reducer gives the exact histogram.
    ByteChunks source;
    source.chunks = 200;
    HistogramMapper mapper{&source};
    pl::LocalTransport transport;
    const pl::KeyPartition partition(256, 1, 1);
    pl::MapReduce<ByteChunks, HistogramMapper, SumReducer> mr({4, 2, 1 << 20}, partition, transport);
    const auto out = mr.run(source, mapper, SumReducer{});
    REQUIRE(out.results.size() == 256);
    const auto expected = expectedHistogram(200, 4096);
    for (int k = 0; k < 256; ++k) CHECK(out.results[std::size_t(k)] == expected[std::size_t(k)]);
    CHECK(out.stats.items == 200);
    CHECK(out.stats.valuesEmitted == out.stats.valuesKept);
    CHECK(out.stats.valuesSent == 0);
}

TEST_CASE("the slot pool bounds the items in flight and is actually used")
{
    //! A token pool that does nothing is a defect: with slow maps the bound is reached, never passed.
    for (std::size_t slots : {1u, 3u}) {
        ByteChunks source;
        source.chunks = 40;
        source.bytesPerChunk = 256;
        HistogramMapper mapper{&source, 2000};
        pl::LocalTransport transport;
        const pl::KeyPartition partition(256, 1, 1);
        pl::MapReduce<ByteChunks, HistogramMapper, SumReducer> mr({slots, 0, 1 << 20}, partition, transport);
        const auto out = mr.run(source, mapper, SumReducer{});
        CHECK(out.stats.peakSlots <= slots);
        CHECK(std::size_t(source.peak.load()) <= slots);
        // Loads are unlimited and fast, maps slow: without the pool every chunk would be
        // loaded at once, so reaching more than one slot shows the pool is what limits it.
        if (slots > 1) CHECK(source.peak.load() >= 2);
        const auto expected = expectedHistogram(40, 256);
        for (int k = 0; k < 256; ++k) CHECK(out.results[std::size_t(k)] == expected[std::size_t(k)]);
    }
}

namespace {

struct Numbered {
    std::uint32_t key;
    std::uint32_t seq;
};

struct ShuffledSource {
    struct Item {
        int index = 0;
    };
    struct Slot {};
    int next_ = 0;
    bool next(Item& item)
    {
        if (next_ == 16) return false;
        item.index = next_++;
        return true;
    }
    void load(const Item&, Slot&) {}
};

/// Item i emits, for every key, the value seq = (i * 7) % 16: order of arrival is scrambled.
struct NumberMapper {
    using Value = Numbered;
    std::size_t maxValues(const ShuffledSource::Item&) const { return 100; }
    void map(const ShuffledSource::Item& item, const ShuffledSource::Slot&, pl::Emitter<Numbered>& out)
    {
        for (std::uint32_t k = 0; k < 100; ++k) out.emit(Numbered{k, std::uint32_t(item.index * 7 % 16)});
    }
};

struct OrderChecker {
    using Result = std::uint32_t; // 1 if the values came sorted by seq
    static constexpr bool kOrdered = true;
    bool before(const Numbered& a, const Numbered& b) const { return a.seq < b.seq; }
    Result identity() const { return 0; }
    void reduce(pl::Key, std::span<Numbered> values, Result& out) const
    {
        out = values.size() == 16 && std::is_sorted(values.begin(), values.end(),
                                                     [](const Numbered& a, const Numbered& b) { return a.seq < b.seq; });
    }
};

struct ThrowingMapper {
    using Value = Numbered;
    std::size_t maxValues(const ShuffledSource::Item&) const { return 1; }
    void map(const ShuffledSource::Item& item, const ShuffledSource::Slot&, pl::Emitter<Numbered>& out)
    {
        if (item.index == 5) throw std::runtime_error("mapper failed on item 5");
        out.emit(Numbered{0, 0});
    }
};

struct OverflowingMapper {
    using Value = Numbered;
    std::size_t maxValues(const ShuffledSource::Item&) const { return 1; }
    void map(const ShuffledSource::Item&, const ShuffledSource::Slot&, pl::Emitter<Numbered>& out)
    {
        out.emit(Numbered{0, 0});
        out.emit(Numbered{1, 0}); // breaks the maxValues() contract
    }
};

struct CountReducer {
    using Result = std::uint32_t;
    Result identity() const { return 0; }
    void reduce(pl::Key, std::span<Numbered> values, Result& out) const { out = std::uint32_t(values.size()); }
};

} // namespace

TEST_CASE("an ordered reducer sees each key's values in its order whatever the arrival order")
{
    //! The sort stage orders within a key (front to back for compositing).
    ShuffledSource source;
    NumberMapper mapper;
    pl::LocalTransport transport;
    const pl::KeyPartition partition(10, 10, 1);
    pl::MapReduce<ShuffledSource, NumberMapper, OrderChecker> mr({4, 0, 1 << 20}, partition, transport);
    const auto out = mr.run(source, mapper, OrderChecker{});
    for (auto r : out.results) CHECK(r == 1u);
}

TEST_CASE("an exception in a mapper ends the run and reaches the caller")
{
    //! Exceptions go to one place (STYLE.md habit 10): the graph is cancelled, run() rethrows, nothing hangs.
    ShuffledSource source;
    ThrowingMapper mapper;
    pl::LocalTransport transport;
    const pl::KeyPartition partition(4, 1, 1);
    pl::MapReduce<ShuffledSource, ThrowingMapper, CountReducer> mr({2, 1, 1 << 20}, partition, transport);
    CHECK_THROWS_WITH(mr.run(source, mapper, CountReducer{}), "mapper failed on item 5");
}

TEST_CASE("a mapper that emits more than it declared is stopped")
{
    //! The emitter's capacity is a memory bound, so breaking it is a checked error, not an overflow.
    ShuffledSource source;
    OverflowingMapper mapper;
    pl::LocalTransport transport;
    const pl::KeyPartition partition(4, 1, 1);
    pl::MapReduce<ShuffledSource, OverflowingMapper, CountReducer> mr({2, 1, 1 << 20}, partition, transport);
    CHECK_THROWS_AS(mr.run(source, mapper, CountReducer{}), vx::Error);
}

namespace {

/// Item i emits one value for each key k in [lo, hi) with k % 16 == i.
struct KeySpanMapper {
    using Value = Numbered;
    std::uint32_t lo = 0, hi = 0;
    std::size_t maxValues(const ShuffledSource::Item&) const { return (hi - lo) / 16 + 1; }
    void map(const ShuffledSource::Item& item, const ShuffledSource::Slot&, pl::Emitter<Numbered>& out)
    {
        for (std::uint32_t k = lo; k < hi; ++k)
            if (k % 16 == std::uint32_t(item.index)) out.emit(Numbered{k, 0});
    }
};

} // namespace

TEST_CASE("a run reaching fewer keys than the run before leaves identity where it did not reach")
{
    //! The store sorts by ranges of keys (2048 a range) and resets only ranges that had values:
    //! 100x100 keys (five ranges), runs over shrinking, moving, empty and whole key spans.
    pl::LocalTransport transport;
    const pl::KeyPartition partition(100, 100, 1);
    KeySpanMapper mapper;
    pl::MapReduce<ShuffledSource, KeySpanMapper, CountReducer> mr({4, 0, 1 << 20}, partition, transport);
    for (const auto& [lo, hi] : {std::pair{0u, 10000u}, std::pair{0u, 3000u}, std::pair{7000u, 9000u}, std::pair{0u, 0u},
                                 std::pair{2047u, 2049u}, std::pair{0u, 10000u}}) {
        CAPTURE(lo);
        CAPTURE(hi);
        ShuffledSource source;
        mapper.lo = lo, mapper.hi = hi;
        const auto& out = mr.run(source, mapper, CountReducer{});
        REQUIRE(out.results.size() == 10000);
        std::size_t wrong = 0;
        for (std::uint32_t k = 0; k < 10000; ++k) wrong += out.results[k] != ((k >= lo && k < hi) ? 1u : 0u);
        CHECK(wrong == 0);
    }
}

TEST_CASE("runs are repeatable on one MapReduce object")
{
    //! Slots persist across frames; a second run starts from a clean store.
    ByteChunks a, b;
    a.chunks = b.chunks = 10;
    HistogramMapper ma{&a}, mb{&b};
    pl::LocalTransport transport;
    const pl::KeyPartition partition(256, 1, 1);
    pl::MapReduce<ByteChunks, HistogramMapper, SumReducer> mr({3, 1, 1 << 20}, partition, transport);
    const auto first = mr.run(a, ma, SumReducer{});
    const auto second = mr.run(b, mb, SumReducer{});
    CHECK(first.results == second.results);
}

namespace {

/// An asynchronous mapper shaped like the GPU stage: mapAsync() queues the work for a
/// completion thread of its own and returns; that thread emits and calls done() later.
class CompletionThreadMapper {
public:
    using Value = Count;
    ~CompletionThreadMapper() { stop(); }
    std::size_t maxValues(const ByteChunks::Item&) const { return 256; }
    void mapAsync(const ByteChunks::Item& item, ByteChunks::Slot& slot, pl::Emitter<Count>& out, pl::AsyncDone done)
    {
        if (item.index == failOn) throw std::runtime_error("enqueue failed on item " + std::to_string(item.index));
        std::lock_guard lock(m_mutex);
        m_queue.push_back(Job{item.index, &slot, &out, std::move(done)});
        ++submitted;
        m_cv.notify_one();
    }
    void stop()
    {
        {
            std::lock_guard lock(m_mutex);
            m_stop = true;
        }
        m_cv.notify_all();
        if (m_thread.joinable()) m_thread.join();
    }
    int failOn = -1;      ///< mapAsync throws for this item
    int failAsyncOn = -1; ///< done(error) for this item
    std::atomic<int> submitted{0}, completed{0};

private:
    struct Job {
        int index;
        ByteChunks::Slot* slot;
        pl::Emitter<Count>* out;
        pl::AsyncDone done;
    };
    void loop()
    {
        for (;;) {
            Job job;
            {
                std::unique_lock lock(m_mutex);
                m_cv.wait(lock, [&] { return m_stop || !m_queue.empty(); });
                if (m_queue.empty()) return;
                job = std::move(m_queue.front());
                m_queue.erase(m_queue.begin());
            }
            std::this_thread::sleep_for(std::chrono::microseconds(200)); // "the device is busy"
            if (job.index == failAsyncOn) {
                job.done(std::make_exception_ptr(std::runtime_error("device failed on item " + std::to_string(job.index))));
            } else {
                std::uint32_t local[256] = {};
                for (std::uint8_t b : job.slot->bytes) ++local[b];
                for (std::uint32_t k = 0; k < 256; ++k)
                    if (local[k]) job.out->emit(Count{k, local[k]});
                job.done(nullptr);
            }
            ++completed;
        }
    }
    std::mutex m_mutex;
    std::condition_variable m_cv;
    std::vector<Job> m_queue;
    bool m_stop = false;
    std::thread m_thread{[this] { loop(); }};
};

} // namespace

TEST_CASE("an asynchronous mapper completing on its own thread gives the synchronous result")
{
    //! The GPU stage's shape: an async_node whose work finishes outside the graph; every item is done exactly once.
    ByteChunks source;
    source.chunks = 120;
    CompletionThreadMapper mapper;
    pl::LocalTransport transport;
    const pl::KeyPartition partition(256, 1, 1);
    pl::MapReduce<ByteChunks, CompletionThreadMapper, SumReducer> mr({3, 2, 1 << 20}, partition, transport);
    const auto out = mr.run(source, mapper, SumReducer{});
    const auto expected = expectedHistogram(120, 4096);
    for (int k = 0; k < 256; ++k) CHECK(out.results[std::size_t(k)] == expected[std::size_t(k)]);
    CHECK(out.stats.items == 120);
    CHECK(mapper.submitted.load() == 120);
    CHECK(mapper.completed.load() == 120);
    CHECK(out.stats.peakSlots <= 3);
    // The same object runs again (frames).
    ByteChunks again;
    again.chunks = 120;
    CHECK(mr.run(again, mapper, SumReducer{}).results == out.results);
}

TEST_CASE("a failure reported by an asynchronous mapper ends the run and reaches the caller")
{
    //! done(error) from the completion thread: reading stops, what is in flight drains, run() rethrows.
    for (bool atEnqueue : {false, true}) {
        CAPTURE(atEnqueue);
        ByteChunks source;
        source.chunks = 200;
        CompletionThreadMapper mapper;
        (atEnqueue ? mapper.failOn : mapper.failAsyncOn) = 7;
        pl::LocalTransport transport;
        const pl::KeyPartition partition(256, 1, 1);
        pl::MapReduce<ByteChunks, CompletionThreadMapper, SumReducer> mr({2, 1, 1 << 20}, partition, transport);
        CHECK_THROWS_WITH(mr.run(source, mapper, SumReducer{}),
                          atEnqueue ? "enqueue failed on item 7" : "device failed on item 7");
        CHECK(source.next_ < 200); // stopped reading long before the end
        mapper.stop();
        CHECK(mapper.completed.load() == mapper.submitted.load()); // nothing left behind
    }
}
