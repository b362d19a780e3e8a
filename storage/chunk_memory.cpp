#include "storage/chunk_memory.hpp"

#include <sys/mman.h>

#include <algorithm>
#include <cstdint>
#include <mutex>
#include <unordered_map>

namespace vx::storage {
namespace {

constexpr std::size_t kHuge = std::size_t(2) << 20;
constexpr std::size_t kBlock = std::size_t(64) << 20;
constexpr std::size_t kGrain = std::size_t(64) << 10; // sizes rounded up to this

class ChunkMemory {
public:
    void* allocate(std::size_t bytes)
    {
        const std::size_t size = roundUp(bytes, kGrain);
        std::lock_guard lock(m_mutex);
        std::vector<void*>& free = m_free[size];
        if (!free.empty()) {
            void* p = free.back();
            free.pop_back();
            return p;
        }
        if (m_used + size > m_blockSize) {
            // A fresh block; the rest of the old one stays unused (at most one buffer's worth).
            const std::size_t n = std::max(kBlock, roundUp(size, kHuge));
            m_blocks.reserve(m_blocks.size() + 1);
            m_block = static_cast<std::byte*>(::operator new(n, std::align_val_t(kHuge)));
            m_blocks.push_back(m_block);
#if defined(MADV_HUGEPAGE)
            ::madvise(m_block, n, MADV_HUGEPAGE); // advice only: without it the pages are small
#endif
            m_blockSize = n;
            m_used = 0;
        }
        void* p = m_block + m_used;
        m_used += size;
        return p;
    }
    void release(void* p, std::size_t bytes) noexcept
    {
        const std::size_t size = roundUp(bytes, kGrain);
        std::lock_guard lock(m_mutex);
        try {
            m_free[size].push_back(p);
        } catch (...) { // no memory for the list entry: the buffer is lost to reuse, nothing else
        }
    }

private:
    static std::size_t roundUp(std::size_t n, std::size_t to) { return (n + to - 1) / to * to; }

    std::mutex m_mutex;
    std::unordered_map<std::size_t, std::vector<void*>> m_free;
    std::vector<std::byte*> m_blocks; // every block, for as long as the process runs
    std::byte* m_block = nullptr;
    std::size_t m_blockSize = 0, m_used = 0;
};

/// Never destroyed: buffers may be freed by thread_local scratch of worker threads that
/// outlive static destruction. Reachable through this pointer, so not a leak to LSan.
ChunkMemory& pool()
{
    static ChunkMemory* p = new ChunkMemory;
    return *p;
}

} // namespace

void* chunkMemoryAllocate(std::size_t bytes) { return pool().allocate(bytes); }

void chunkMemoryRelease(void* p, std::size_t bytes) noexcept { pool().release(p, bytes); }

} // namespace vx::storage
