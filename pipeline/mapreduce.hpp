/// @file pipeline/mapreduce.hpp
/// @brief The streaming MapReduce library: Chunk source -> Mapper -> Partition -> Sort ->
///        Reducer on one oneTBB flow graph, bounded by token pools. Host compilers only.
///
/// It knows nothing about volumes (DESIGN.md). The user supplies three parts:
///   Source   Item, Slot; bool next(Item&) (called serially, in plan order);
///            void load(const Item&, Slot&) (fills a reusable slot: read, decode, assemble)
///   Mapper   Value (a Record: trivially copyable with a dense `key`);
///            std::size_t maxValues(const Item&) (upper bound on what map() emits for it);
///            void map(const Item&, const Slot&, Emitter<Value>&) (may run concurrently)
///            or, for work that completes outside the graph (a GPU), an AsyncMapper:
///            void mapAsync(const Item&, Slot&, Emitter<Value>&, AsyncDone done): enqueues and
///            returns; done(error) is called exactly once, from any thread, after the last
///            value was emitted. It runs in an async_node, so no TBB worker waits for it.
///   Reducer  Result; Result identity(); void reduce(Key, std::span<Value>, Result&)
///            optional: static constexpr bool kOrdered = true; bool before(a, b) to order the
///            values of one key (front to back) before reduce() sees them.
/// Partition (key -> rank), transport, counting sort, scheduling, memory bounds and tracing
/// belong to the library.
///
/// Data flow of run() (every arrow bounded):
///
///   input_node(next) --+
///                      +--> join(reserving) --> load --> map --> partition --+--> ingest (local)
///   free slots (N) ----+       ^                                             |
///        ^                     |                                             +--> transport.send
///        +---- slot returned after partition ---------------------------------+      |
///   transport receiver (other ranks' batches) --> ingest <----------------------------+
///   ... after the graph drains and the exchange ends:
///   counting sort by key (dense, O(n)) --> order within key --> reduce per key (parallel)
///
/// A slot holds one item's loaded bytes and its emitted values, so N slots bound both the
/// input and the map output in flight, whatever the volume size.
#pragma once

#include <algorithm>
#include <array>
#include <atomic>
#include <concepts>
#include <condition_variable>
#include <cstring>
#include <exception>
#include <functional>
#include <mutex>
#include <optional>
#include <span>
#include <tuple>
#include <type_traits>
#include <utility>
#include <vector>

#include <tbb/flow_graph.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>

#include "pipeline/error.hpp"
#include "pipeline/mapreduce_stats.hpp"
#include "pipeline/partition.hpp"
#include "pipeline/sort_within_key.hpp"
#include "pipeline/token_pool.hpp"
#include "pipeline/trace.hpp"
#include "pipeline/transport.hpp"

namespace vx::pipeline {

template <class V>
concept Record = std::is_trivially_copyable_v<V> && requires(const V& v) {
    { v.key } -> std::convertible_to<Key>;
};

/// Where a Mapper puts its values: a fixed-capacity array shared by the tasks mapping one
/// item. Thread-safe; exceeding the item's maxValues() is a contract violation (VX_CHECK).
template <Record V>
class Emitter {
public:
    Emitter(V* data, std::size_t capacity) noexcept : m_data(data), m_capacity(capacity) {}
    void emit(const V& v) { *reserve(1) = v; }
    /// Room for n values written by the caller.
    V* reserve(std::size_t n)
    {
        const std::size_t at = m_count.fetch_add(n, std::memory_order_relaxed);
        VX_CHECK(at + n <= m_capacity);
        return m_data + at;
    }
    void emit(std::span<const V> vs)
    {
        if (!vs.empty()) std::memcpy(static_cast<void*>(reserve(vs.size())), vs.data(), vs.size_bytes());
    }
    std::size_t size() const noexcept { return m_count.load(std::memory_order_relaxed); }
    std::size_t capacity() const noexcept { return m_capacity; }

private:
    V* m_data;
    std::size_t m_capacity;
    std::atomic<std::size_t> m_count{0};
};

template <class S>
concept ChunkSource = requires(S& s, typename S::Item& item, const typename S::Item& citem, typename S::Slot& slot) {
    { s.next(item) } -> std::same_as<bool>;
    { s.load(citem, slot) };
} && std::copyable<typename S::Item> && std::default_initializable<typename S::Slot>;

template <class M, class S>
concept MapperFor = Record<typename M::Value> &&
    requires(M& m, const typename S::Item& item, const typename S::Slot& slot, Emitter<typename M::Value>& e) {
        { m.maxValues(item) } -> std::convertible_to<std::size_t>;
        { m.map(item, slot, e) };
    };

/// Completion of an asynchronous map: error is null on success.
using AsyncDone = std::function<void(std::exception_ptr error)>;

template <class M, class S>
concept AsyncMapperFor = Record<typename M::Value> &&
    requires(M& m, const typename S::Item& item, typename S::Slot& slot, Emitter<typename M::Value>& e, AsyncDone done) {
        { m.maxValues(item) } -> std::convertible_to<std::size_t>;
        { m.mapAsync(item, slot, e, std::move(done)) };
    };

template <class R, class V>
concept ReducerFor = std::is_trivially_copyable_v<typename R::Result> &&
    requires(const R& r, Key k, std::span<V> values, typename R::Result& out) {
        { r.identity() } -> std::same_as<typename R::Result>;
        { r.reduce(k, values, out) };
    };

template <class R, class V>
concept OrderedReducer = ReducerFor<R, V> && R::kOrdered && requires(const R& r, const V& a, const V& b) {
    { r.before(a, b) } -> std::convertible_to<bool>;
};

struct MapReduceConfig {
    std::size_t slots = 8;            ///< items (loaded bytes + map output) in flight
    std::size_t loadConcurrency = 1;  ///< parallel load() calls; 0 = unlimited
    std::size_t batchBytes = 1 << 20; ///< size at which a batch for another rank is sent
};


template <class Result>
struct MapReduceOutput {
    std::vector<Result> results; ///< one per owned key, in KeyPartition::localIndex order
    MapReduceStats stats;
};

template <ChunkSource Source, class Mapper, ReducerFor<typename Mapper::Value> Reducer>
    requires MapperFor<Mapper, Source> || AsyncMapperFor<Mapper, Source>
class MapReduce {
public:
    using Item = typename Source::Item;
    using Value = typename Mapper::Value;
    using Result = typename Reducer::Result;

    MapReduce(const MapReduceConfig& config, const KeyPartition& partition, Transport& transport)
        : m_config(config), m_partition(partition), m_transport(transport),
          m_slots(config.slots, [](std::size_t) { return std::make_unique<SlotBox>(); })
    {
        if (partition.ranks() != transport.size())
            throw Error("mapreduce: partition has " + std::to_string(partition.ranks()) + " ranks, transport " +
                        std::to_string(transport.size()));
        if (config.batchBytes < sizeof(Value)) throw Error("mapreduce: batch smaller than one value");
        m_store.reset(partition.ownedCount(transport.rank()));
    }

    /// Runs one MapReduce over everything source.next() yields. Reusable: slots, batches and
    /// result arrays persist across runs (frames), so steady-state runs allocate little.
    /// The returned output stays valid until the next run().
    /// @throw whatever a user part throws (the graph is cancelled first), vx::Error.
    const MapReduceOutput<Result>& run(Source& source, Mapper& mapper, const Reducer& reducer)
    {
        const int me = m_transport.rank();
        m_store.reset(m_partition.ownedCount(me));
        m_slots.resetPeak();
        MapReduceOutput<Result>& out = m_output;
        out.stats = {};
        std::atomic<std::size_t> items{0}, emitted{0}, kept{0}, sent{0};
        std::atomic<bool> failed{false};
        std::exception_ptr asyncError; // first failure of an asynchronous map
        std::mutex asyncErrorMutex;
        AsyncFlight flight; // outlives the graph: done() touches the graph until it finishes

        m_received = 0; // before the exchange opens: batches may arrive at once (MPI thread)
        m_transport.beginExchange([this](int, std::span<const std::byte> bytes) {
            VX_CHECK(bytes.size() % sizeof(Value) == 0);
            trace::ScopedSpan span("receive", -1, bytes.size());
            const std::span<const Value> values(reinterpret_cast<const Value*>(bytes.data()), bytes.size() / sizeof(Value));
            m_store.ingest(values, m_partition, m_transport.rank());
            m_received.fetch_add(bytes.size() / sizeof(Value), std::memory_order_relaxed);
        });
        struct ExchangeGuard { // ends the exchange on the error path too
            Transport& t; bool open = true;
            void end() { if (open) { open = false; t.endExchange(); } }
            ~ExchangeGuard() { try { end(); } catch (...) {} }
        } guard{m_transport};

        const std::uint64_t t0 = trace::nowNs();
        {
            namespace flow = tbb::flow;
            flow::graph g;
            bool exhausted = false;
            flow::input_node<Item> input(g, [&](tbb::flow_control& fc) -> Item {
                Item item{};
                if (exhausted || failed.load(std::memory_order_relaxed) || !source.next(item)) {
                    exhausted = true;
                    fc.stop();
                }
                return item;
            });
            flow::buffer_node<SlotBox*> freeSlots(g);
            flow::join_node<std::tuple<Item, SlotBox*>, flow::reserving> admit(g);
            const std::size_t loadConcurrency = m_config.loadConcurrency == 0 ? std::size_t(flow::unlimited) : m_config.loadConcurrency;
            flow::function_node<std::tuple<Item, SlotBox*>, SlotBox*> load(
                g, loadConcurrency, [&](const std::tuple<Item, SlotBox*>& work) {
                    SlotBox* box = std::get<1>(work);
                    m_slots.acquired();
                    box->item = std::get<0>(work);
                    source.load(box->item, box->slot);
                    return box;
                });
            flow::function_node<SlotBox*, flow::continue_msg> partition(g, flow::unlimited, [&](SlotBox* box) {
                if (box->error) {
                    // An asynchronous map failed: keep the first error, read nothing more, and
                    // let what is in flight drain; run() rethrows after the graph is idle.
                    std::lock_guard lock(asyncErrorMutex);
                    if (!asyncError) asyncError = box->error;
                    failed.store(true, std::memory_order_relaxed);
                    box->error = nullptr;
                } else {
                    route(std::span<const Value>(box->values.data(), box->count), kept, sent);
                }
                m_slots.released();
                freeSlots.try_put(box);
                return flow::continue_msg{};
            });
            const auto prepare = [&](SlotBox* box) -> Emitter<Value>& {
                const std::size_t capacity = mapper.maxValues(box->item);
                if (box->values.size() < capacity) box->values.resize(capacity);
                box->emitter.emplace(box->values.data(), capacity);
                return *box->emitter;
            };
            if constexpr (AsyncMapperFor<Mapper, Source>) {
                using AsyncNode = flow::async_node<SlotBox*, SlotBox*>;
                AsyncNode map(g, flow::unlimited, [&](SlotBox* box, typename AsyncNode::gateway_type& gateway) {
                    Emitter<Value>& emitter = prepare(box);
                    items.fetch_add(1, std::memory_order_relaxed);
                    gateway.reserve_wait(); // the graph is not idle until done() below
                    flight.add();
                    AsyncDone done = [box, &gateway, &emitted, &flight](std::exception_ptr error) {
                        box->count = box->emitter->size();
                        emitted.fetch_add(box->count, std::memory_order_relaxed);
                        box->error = error;
                        gateway.try_put(box);
                        gateway.release_wait();
                        flight.finish();
                    };
                    try {
                        trace::ScopedSpan span("submit", std::int64_t(items.load(std::memory_order_relaxed)));
                        mapper.mapAsync(box->item, box->slot, emitter, done);
                    } catch (...) { // mapAsync threw, so it will not call done
                        done(std::current_exception());
                    }
                });
                flow::make_edge(load, map);
                flow::make_edge(map, partition);
                try {
                    connectAndRun(g, input, freeSlots, admit, load);
                } catch (...) {
                    // A node threw and the graph is cancelled, but batches are still in flight
                    // outside it: wait for their done() before the graph goes away.
                    flight.waitIdle();
                    throw;
                }
                flight.waitIdle(); // the last done() may still be returning
            } else {
                flow::function_node<SlotBox*, SlotBox*> map(g, flow::unlimited, [&](SlotBox* box) {
                    Emitter<Value>& emitter = prepare(box);
                    {
                        trace::ScopedSpan span("map", std::int64_t(items.fetch_add(1)));
                        mapper.map(box->item, box->slot, emitter);
                    }
                    box->count = emitter.size();
                    emitted.fetch_add(box->count, std::memory_order_relaxed);
                    return box;
                });
                flow::make_edge(load, map);
                flow::make_edge(map, partition);
                connectAndRun(g, input, freeSlots, admit, load);
            }
        }
        if (asyncError) std::rethrow_exception(asyncError);
        const std::uint64_t t1 = trace::nowNs();
        {
            trace::ScopedSpan span("exchange");
            guard.end();
        }
        const std::uint64_t t2 = trace::nowNs();

        // Results of a run that reduced nothing stay identity: skip refilling them (per pixel
        // at 2048^2 that is 64 MiB a frame when a GPU composites on the device). A run that
        // did reduce resets, range by range, only what it or an earlier run wrote.
        const bool anyValues = !m_store.empty();
        const std::size_t owned = m_partition.ownedCount(me);
        if (out.results.size() != owned || (!anyValues && !m_resultsIdentity)) {
            out.results.assign(owned, reducer.identity()); // reuses capacity
            m_rangeReduced.assign(m_store.ranges(), 0);
        }
        m_resultsIdentity = !anyValues;
        sortAndReduce(reducer, out.results, out.stats);

        MapReduceStats& s = out.stats;
        s.items = items.load();
        s.valuesEmitted = emitted.load();
        s.valuesKept = kept.load();
        s.valuesSent = sent.load();
        s.valuesReceived = m_received.load();
        s.bytesReceived = s.valuesReceived * sizeof(Value);
        s.bytesSent = m_sentBytes.exchange(0);
        s.batchesSent = m_sentBatches.exchange(0);
        s.peakSlots = m_slots.peakInFlight();
        s.mapPhaseMs = double(t1 - t0) * 1e-6;
        s.exchangeMs = double(t2 - t1) * 1e-6;
        return out;
    }


private:
    struct SlotBox {
        typename Source::Slot slot;
        Item item{};
        std::vector<Value> values; // grows to the largest maxValues() seen, then stays
        std::size_t count = 0;
        std::optional<Emitter<Value>> emitter; // lives as long as an asynchronous map
        std::exception_ptr error;              // set by a failed asynchronous map
    };

    /// Asynchronous maps not yet done.
    struct AsyncFlight {
        std::mutex mutex;
        std::condition_variable cv;
        int count = 0;
        void add()
        {
            std::lock_guard lock(mutex);
            ++count;
        }
        void finish()
        {
            std::lock_guard lock(mutex);
            --count;
            cv.notify_all();
        }
        void waitIdle()
        {
            std::unique_lock lock(mutex);
            cv.wait(lock, [&] { return count == 0; });
        }
    };

    template <class Graph, class Input, class FreeSlots, class Admit, class Load>
    void connectAndRun(Graph& g, Input& input, FreeSlots& freeSlots, Admit& admit, Load& load)
    {
        tbb::flow::make_edge(input, tbb::flow::input_port<0>(admit));
        tbb::flow::make_edge(freeSlots, tbb::flow::input_port<1>(admit));
        tbb::flow::make_edge(admit, load);
        for (std::size_t i = 0; i < m_slots.size(); ++i) freeSlots.try_put(m_slots.token(i));
        input.activate();
        g.wait_for_all();
    }

    /// Values received for reduction here, bucketed on arrival by range of local key index
    /// (kRangeKeys keys a range) into the arriving thread's own buckets: no atomic or lock per
    /// value, and the counting sort then runs range by range on data that fits a core's
    /// caches, over the ranges that received values only. Buckets keep their capacity across
    /// runs (fresh large allocations cost a page fault per 4 KiB).
    class Store {
    public:
        static constexpr unsigned kRangeShift = 11;
        static constexpr std::uint32_t kRangeKeys = 1u << kRangeShift;

        /// Not while values arrive (between runs).
        void reset(std::uint32_t ownedKeys)
        {
            m_keys = ownedKeys;
            m_ranges = std::max<std::size_t>(1, (std::size_t(ownedKeys) + kRangeKeys - 1) >> kRangeShift);
            for (Buckets& t : m_threads) {
                if (t.ranges.size() != m_ranges) t.ranges.resize(m_ranges);
                for (auto& r : t.ranges) r.clear();
            }
            m_any.store(false, std::memory_order_relaxed);
        }
        void ingest(std::span<const Value> values, const KeyPartition& partition, int me)
        {
            if (values.empty()) return;
            trace::ScopedSpan span("sort", -1, values.size_bytes());
            Buckets& t = m_threads.local();
            if (t.ranges.size() != m_ranges) t.ranges.resize(m_ranges); // a thread new since reset
            for (const Value& v : values) {
                const Key key = v.key;
                VX_CHECK(key < partition.numKeys() && partition.owner(key) == me);
                t.ranges[partition.localIndex(key) >> kRangeShift].push_back(v);
            }
            m_any.store(true, std::memory_order_relaxed);
        }
        bool empty() const noexcept { return !m_any.load(std::memory_order_relaxed); }
        std::uint32_t keys() const noexcept { return m_keys; }
        std::size_t ranges() const noexcept { return m_ranges; }
        /// Calls f(values) for every bucket of range r (each thread's that received some).
        template <class F>
        void forRange(std::size_t r, F&& f) const
        {
            for (const Buckets& t : m_threads)
                if (r < t.ranges.size() && !t.ranges[r].empty()) f(std::span<const Value>(t.ranges[r]));
        }

    private:
        struct Buckets {
            std::vector<std::vector<Value>> ranges;
        };
        tbb::enumerable_thread_specific<Buckets> m_threads;
        std::uint32_t m_keys = 0;
        std::size_t m_ranges = 1;
        std::atomic<bool> m_any{false};
    };

    void route(std::span<const Value> values, std::atomic<std::size_t>& kept, std::atomic<std::size_t>& sent)
    {
        if (values.empty()) return;
        trace::ScopedSpan span("partition", -1, values.size_bytes());
        const int me = m_transport.rank();
        if (m_transport.size() == 1) {
            kept.fetch_add(values.size(), std::memory_order_relaxed);
            m_store.ingest(values, m_partition, me);
            return;
        }
        const std::size_t perBatch = std::max<std::size_t>(1, m_config.batchBytes / sizeof(Value));
        std::vector<std::vector<Value>> outgoing(std::size_t(m_transport.size()));
        std::vector<Value> local;
        auto flush = [&](int dest) {
            std::vector<Value>& b = outgoing[std::size_t(dest)];
            if (b.empty()) return;
            trace::ScopedSpan sendSpan("send", -1, b.size() * sizeof(Value));
            m_transport.send(dest, std::as_bytes(std::span<const Value>(b)));
            sent.fetch_add(b.size(), std::memory_order_relaxed);
            m_sentBytes.fetch_add(b.size() * sizeof(Value), std::memory_order_relaxed);
            m_sentBatches.fetch_add(1, std::memory_order_relaxed);
            b.clear();
        };
        for (const Value& v : values) {
            const int dest = m_partition.owner(v.key);
            if (dest == me) {
                local.push_back(v);
                continue;
            }
            std::vector<Value>& b = outgoing[std::size_t(dest)];
            if (b.empty()) b.reserve(perBatch);
            b.push_back(v);
            if (b.size() >= perBatch) flush(dest);
        }
        for (int dest = 0; dest < m_transport.size(); ++dest) flush(dest);
        kept.fetch_add(local.size(), std::memory_order_relaxed);
        m_store.ingest(local, m_partition, me);
    }

    void sortAndReduce(const Reducer& reducer, std::vector<Result>& results, MapReduceStats& stats)
    {
        const int me = m_transport.rank();
        if (m_store.empty()) return; // nothing reached this rank (a GPU reduced on the device): results stay identity
        const std::size_t keys = m_store.keys(), ranges = m_store.ranges();
        const std::uint64_t t0 = trace::nowNs();
        // Counting sort, range by range: where each range's values go (in range order), then
        // per range the per-key counts, offsets and scatter, with cursors of its own.
        std::vector<std::uint64_t>& rangeStart = m_rangeStart;
        rangeStart.assign(ranges + 1, 0);
        for (std::size_t r = 0; r < ranges; ++r) {
            std::uint64_t n = 0;
            m_store.forRange(r, [&](std::span<const Value> values) { n += values.size(); });
            rangeStart[r + 1] = rangeStart[r] + n;
        }
        const auto emptyRange = [&](std::size_t r) { return rangeStart[r] == rangeStart[r + 1]; };
        std::vector<std::uint64_t>& offsets = m_offsets; // (set for the keys of non-empty ranges)
        offsets.resize(keys);
        std::vector<Value>& sorted = m_sorted;
        sorted.resize(rangeStart[ranges]);
        {
            trace::ScopedSpan span("sort", -1, sorted.size() * sizeof(Value));
            tbb::parallel_for(tbb::blocked_range<std::size_t>(0, ranges, 1), [&](const tbb::blocked_range<std::size_t>& rr) {
                std::array<std::uint64_t, Store::kRangeKeys> cursor;
                for (std::size_t r = rr.begin(); r != rr.end(); ++r) {
                    if (emptyRange(r)) continue;
                    const std::size_t k0 = r << Store::kRangeShift, n = std::min<std::size_t>(Store::kRangeKeys, keys - k0);
                    std::fill_n(cursor.begin(), n, 0);
                    m_store.forRange(r, [&](std::span<const Value> values) {
                        for (const Value& v : values) ++cursor[m_partition.localIndex(v.key) - k0];
                    });
                    std::uint64_t at = rangeStart[r];
                    for (std::size_t i = 0; i < n; ++i) {
                        offsets[k0 + i] = at;
                        const std::uint64_t c = cursor[i];
                        cursor[i] = at;
                        at += c;
                    }
                    m_store.forRange(r, [&](std::span<const Value> values) {
                        for (const Value& v : values) sorted[cursor[m_partition.localIndex(v.key) - k0]++] = v;
                    });
                }
            });
        }
        const std::uint64_t t1 = trace::nowNs();
        {
            trace::ScopedSpan span("reduce", -1, sorted.size() * sizeof(Value));
            tbb::parallel_for(tbb::blocked_range<std::size_t>(0, ranges, 1), [&](const tbb::blocked_range<std::size_t>& rr) {
                for (std::size_t r = rr.begin(); r != rr.end(); ++r) {
                    const std::size_t k0 = r << Store::kRangeShift, k1 = std::min<std::size_t>(k0 + Store::kRangeKeys, keys);
                    if (emptyRange(r)) { // identity, as the results of a range this run did not reach
                        if (m_rangeReduced[r])
                            std::fill(results.begin() + std::ptrdiff_t(k0), results.begin() + std::ptrdiff_t(k1), reducer.identity());
                        m_rangeReduced[r] = 0;
                        continue;
                    }
                    m_rangeReduced[r] = 1;
                    for (std::size_t k = k0; k != k1; ++k) {
                        const std::span<Value> seg(sorted.data() + offsets[k], sorted.data() + (k + 1 < k1 ? offsets[k + 1] : rangeStart[r + 1]));
                        results[k] = reducer.identity();
                        if (seg.empty()) continue;
                        if constexpr (OrderedReducer<Reducer, Value>)
                            sortWithinKey(seg.data(), seg.size(), [&](const Value& a, const Value& b) { return reducer.before(a, b); });
                        reducer.reduce(m_partition.keyAt(me, std::uint32_t(k)), seg, results[k]);
                    }
                }
            });
        }
        const std::uint64_t t2 = trace::nowNs();
        stats.sortMs = double(t1 - t0) * 1e-6;
        stats.reduceMs = double(t2 - t1) * 1e-6;
    }

    MapReduceConfig m_config;
    const KeyPartition& m_partition;
    Transport& m_transport;
    TokenPool<SlotBox> m_slots;
    Store m_store;
    std::atomic<std::size_t> m_received{0};
    MapReduceOutput<Result> m_output;
    bool m_resultsIdentity = false; ///< m_output.results hold identity only
    std::vector<Value> m_sorted;
    std::vector<std::uint64_t> m_offsets;      ///< first sorted position of each key
    std::vector<std::uint64_t> m_rangeStart;   ///< first sorted position of each key range (and the end)
    std::vector<unsigned char> m_rangeReduced; ///< per key range: results hold more than identity
    std::atomic<std::size_t> m_sentBytes{0};
    std::atomic<std::size_t> m_sentBatches{0};

public:
    /// Peak of slots out at once during the last run (for the token-bound test).
    std::size_t lastPeakSlots() const noexcept { return m_slots.peakInFlight(); }
};

} // namespace vx::pipeline
