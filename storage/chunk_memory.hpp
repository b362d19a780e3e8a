/// @file storage/chunk_memory.hpp
/// @brief Memory for decoded chunks: large buffers carved out of huge-page blocks and reused
///        through per-size free lists, handed out without zero-filling. Host compilers only.
///
/// A first frame out of core decodes every chunk into a fresh buffer while the chunk cache
/// fills up. From the system allocator each 1 MiB buffer was new memory: zero-filled by
/// std::vector, then faulted in 4 KiB page by page; on the 2-core VM that was half of the
/// decode stage's time (memset 24%, page faults 26% of a 512^3 first frame). Here a buffer
/// comes from a 2 MiB-aligned block advised as huge pages, and a freed one goes back to its
/// size's free list for the next chunk.
#pragma once

#include <cstddef>
#include <new>
#include <utility>
#include <vector>

namespace vx::storage {

/// Buffers of at least kChunkMemoryMin bytes come from the pool; smaller ones from new.
inline constexpr std::size_t kChunkMemoryMin = std::size_t(128) << 10;

/// Thread-safe. Blocks are never returned to the system: the pool holds what the largest
/// working set of decoded chunks needed (the chunk caches bound that), for the next ones.
void* chunkMemoryAllocate(std::size_t bytes);
void chunkMemoryRelease(void* p, std::size_t bytes) noexcept;

/// std::allocator without value-initialization on resize (a decoder overwrites every byte),
/// drawing large buffers from the chunk memory pool.
template <class T>
struct ChunkAllocator {
    using value_type = T;
    ChunkAllocator() noexcept = default;
    template <class U>
    ChunkAllocator(const ChunkAllocator<U>&) noexcept
    {
    }
    T* allocate(std::size_t n)
    {
        const std::size_t bytes = n * sizeof(T);
        if (bytes < kChunkMemoryMin) return static_cast<T*>(::operator new(bytes));
        return static_cast<T*>(chunkMemoryAllocate(bytes));
    }
    void deallocate(T* p, std::size_t n) noexcept
    {
        const std::size_t bytes = n * sizeof(T);
        if (bytes < kChunkMemoryMin) ::operator delete(p);
        else chunkMemoryRelease(p, bytes);
    }
    template <class U>
    void construct(U* p) noexcept
    {
        ::new (static_cast<void*>(p)) U; // default-initialized: no zeroing
    }
    template <class U, class... A>
    void construct(U* p, A&&... a)
    {
        ::new (static_cast<void*>(p)) U(std::forward<A>(a)...);
    }
    template <class U>
    bool operator==(const ChunkAllocator<U>&) const noexcept
    {
        return true;
    }
};

/// Bytes of a decoded chunk.
using ChunkBytes = std::vector<std::byte, ChunkAllocator<std::byte>>;

} // namespace vx::storage
