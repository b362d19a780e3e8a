/// @file stages/brick_cache.hpp
/// @brief Assembled bricks kept in memory across frames, within a byte budget. Host compilers only.
#pragma once

#include <algorithm>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <new>
#include <vector>

#include <sys/mman.h>

namespace vx::stages {

/// Assembled bricks kept across frames, [level][brick id], up to a byte budget (what does not
/// fit is assembled again each frame). Dense bricks sample faster than a window into a whole
/// resident volume would (they stay in cache), so this is how a volume that fits in memory
/// is held. Different bricks may be inserted concurrently; one brick is loaded once a frame.
///
/// The bricks live in large blocks backed by transparent huge pages where the system grants
/// them (madvise): a ray crosses a brick's z-slices 17 KiB apart at 64^3, one 4 KiB page
/// each, so with small pages the CPU mappers spend a good share of their time on TLB misses.
class BrickCache {
public:
    using Brick = std::shared_ptr<const float>;
    void configure(std::size_t levels, std::size_t bricks, std::size_t capacityBytes)
    {
        if (m_bricks.size() == levels && (levels == 0 || m_bricks[0].size() == bricks) && m_capacity == capacityBytes) return;
        m_bricks.assign(levels, std::vector<Entry>(bricks));
        m_capacity = capacityBytes;
        m_bytes = 0;
        std::lock_guard<std::mutex> lock(m_mutex);
        m_block.reset();
        m_blockUsed = m_blockSize = 0;
    }
    /// The kept brick of `count` floats, or nullptr.
    Brick find(int level, std::int64_t id, std::size_t count) const
    {
        const Entry& e = m_bricks[std::size_t(level)][std::size_t(id)];
        return e.count == count ? e.data : nullptr;
    }
    /// Room for a brick of `count` floats if it fits the budget, kept from now on (the caller
    /// fills it before anyone can find it: a brick is loaded once a frame); else nullptr.
    float* insert(int level, std::int64_t id, std::size_t count)
    {
        const std::size_t bytes = count * sizeof(float);
        if (m_bytes.fetch_add(bytes) + bytes > m_capacity) {
            m_bytes.fetch_sub(bytes);
            return nullptr;
        }
        Brick data = allocate(bytes);
        float* p = const_cast<float*>(data.get());
        m_bricks[std::size_t(level)][std::size_t(id)] = Entry{std::move(data), count};
        return p;
    }
    std::size_t bytes() const noexcept { return m_bytes.load(); }

private:
    struct Entry {
        Brick data;
        std::size_t count = 0;
    };
    static constexpr std::size_t kHuge = std::size_t(2) << 20;
    static constexpr std::size_t kBlock = std::size_t(64) << 20;
    /// One block of memory aligned to the huge-page size, advised to the kernel as such.
    struct Block {
        explicit Block(std::size_t n) : size(n)
        {
            base = static_cast<float*>(::operator new(n, std::align_val_t(kHuge)));
#if defined(MADV_HUGEPAGE)
            ::madvise(base, n, MADV_HUGEPAGE); // advice only: without it the pages are small
#endif
        }
        ~Block() { ::operator delete(base, std::align_val_t(kHuge)); }
        Block(const Block&) = delete;
        Block& operator=(const Block&) = delete;
        float* base;
        std::size_t size;
    };
    /// Bricks are carved out of shared blocks (a brick keeps its block alive); 64-byte aligned.
    Brick allocate(std::size_t bytes)
    {
        const std::size_t need = (bytes + 63) / 64 * 64;
        std::lock_guard<std::mutex> lock(m_mutex);
        if (!m_block || m_blockUsed + need > m_blockSize) {
            const std::size_t size = std::max(kBlock, (need + kHuge - 1) / kHuge * kHuge);
            m_block = std::make_shared<Block>(size);
            m_blockSize = size;
            m_blockUsed = 0;
        }
        const float* p = m_block->base + m_blockUsed / sizeof(float);
        m_blockUsed += need;
        return Brick(m_block, p);
    }

    std::vector<std::vector<Entry>> m_bricks;
    std::size_t m_capacity = 0;
    std::atomic<std::size_t> m_bytes{0};
    std::mutex m_mutex; ///< guards the current block
    std::shared_ptr<Block> m_block;
    std::size_t m_blockUsed = 0, m_blockSize = 0;
};

} // namespace vx::stages
