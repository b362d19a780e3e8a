/// @file storage/chunk_cache.hpp
/// @brief A byte-bounded LRU cache of decoded chunks, shared by the tasks that assemble
///        bricks. Host compilers only.
///
/// Thread-safe. A chunk asked for by several tasks at once is decoded once: the first caller
/// runs the loader (outside the cache lock), the others wait for its result. Chunks in use
/// stay alive through their shared_ptr even after eviction, so the bound counts what the
/// cache holds, not what callers still read. Evicted buffers nobody reads any more are
/// handed to the next loader (recycled()): decoding into them needs no zero-filling and no
/// fresh pages, which otherwise cost as much as the decoding itself.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <future>
#include <list>
#include <memory>
#include <mutex>
#include <unordered_map>
#include <vector>

#include "storage/chunk_memory.hpp"

namespace vx::storage {

class ChunkCache {
public:
    using Bytes = ChunkBytes;
    using Ptr = std::shared_ptr<const Bytes>;

    struct Counters {
        std::uint64_t hits = 0;
        std::uint64_t misses = 0;
        std::uint64_t evictions = 0;
    };

    explicit ChunkCache(std::size_t capacityBytes) : m_capacity(capacityBytes) {}

    /// The chunk `key`, from the cache or from load() (which may throw: the error reaches
    /// every waiting caller and nothing is cached; it never returns nullptr).
    Ptr get(std::uint64_t key, const std::function<Ptr()>& load) { return fetch(key, load, true); }

    /// As get(), but a chunk that another caller is loading right now is not waited for:
    /// nullptr then (ask again with get() later). A task that reads many chunks can do its
    /// others first instead of blocking its thread on this one.
    Ptr getUnlessLoading(std::uint64_t key, const std::function<Ptr()>& load) { return fetch(key, load, false); }

    /// A buffer to decode into: an evicted chunk's storage when one is free, else a new one.
    std::shared_ptr<Bytes> recycled()
    {
        std::lock_guard lock(m_mutex);
        if (m_spare.empty()) return std::make_shared<Bytes>();
        std::shared_ptr<Bytes> b = std::move(m_spare.back());
        m_spare.pop_back();
        return b;
    }

    Counters counters() const
    {
        std::lock_guard lock(m_mutex);
        return m_counters;
    }
    std::size_t bytes() const
    {
        std::lock_guard lock(m_mutex);
        return m_bytes;
    }
    std::size_t capacity() const noexcept { return m_capacity; }

private:
    Ptr fetch(std::uint64_t key, const std::function<Ptr()>& load, bool wait)
    {
        std::shared_future<Ptr> pending;
        std::promise<Ptr> promise;
        {
            std::lock_guard lock(m_mutex);
            if (auto it = m_entries.find(key); it != m_entries.end()) {
                ++m_counters.hits;
                m_lru.splice(m_lru.begin(), m_lru, it->second.lru);
                return it->second.value;
            }
            if (auto it = m_loading.find(key); it != m_loading.end()) {
                if (!wait) return nullptr;
                ++m_counters.hits; // decoded once, by the other caller
                pending = it->second;
            } else {
                ++m_counters.misses;
                m_loading.emplace(key, promise.get_future().share());
            }
        }
        if (pending.valid()) return pending.get();
        Ptr value;
        try {
            value = load();
        } catch (...) {
            std::lock_guard lock(m_mutex);
            m_loading.erase(key);
            promise.set_exception(std::current_exception());
            throw;
        }
        {
            std::lock_guard lock(m_mutex);
            m_loading.erase(key);
            insert(key, value);
        }
        promise.set_value(value);
        return value;
    }

    struct Entry {
        Ptr value;
        std::list<std::uint64_t>::iterator lru;
    };

    void insert(std::uint64_t key, const Ptr& value)
    {
        const std::size_t size = value ? value->size() : 0;
        if (size > m_capacity) return; // larger than the whole cache: hand it out, keep nothing
        while (m_bytes + size > m_capacity && !m_lru.empty()) {
            const std::uint64_t victim = m_lru.back();
            m_lru.pop_back();
            auto it = m_entries.find(victim);
            m_bytes -= it->second.value ? it->second.value->size() : 0;
            // Only the cache holds it: nobody reads it any more, so its storage can be reused.
            if (it->second.value && it->second.value.use_count() == 1 && m_spare.size() < kMaxSpare)
                m_spare.push_back(std::const_pointer_cast<Bytes>(std::move(it->second.value)));
            m_entries.erase(it);
            ++m_counters.evictions;
        }
        m_lru.push_front(key);
        m_entries.emplace(key, Entry{value, m_lru.begin()});
        m_bytes += size;
    }

    mutable std::mutex m_mutex;
    std::size_t m_capacity;
    std::size_t m_bytes = 0;
    std::list<std::uint64_t> m_lru; // front: most recent
    std::unordered_map<std::uint64_t, Entry> m_entries;
    std::unordered_map<std::uint64_t, std::shared_future<Ptr>> m_loading;
    static constexpr std::size_t kMaxSpare = 16;
    std::vector<std::shared_ptr<Bytes>> m_spare;
    Counters m_counters;
};

} // namespace vx::storage
