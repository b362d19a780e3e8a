/// @file pipeline/token_pool.hpp
/// @brief A fixed set of reusable buffers whose pointers are the tokens that bound how much
///        work is in flight (oneTBB "create_token_based_system"). Host compilers only.
///
/// The pool owns its objects for its whole life; stages pass T* around and the last stage
/// to touch one gives it back. acquired()/released() keep the high-water mark so a test can
/// assert that the bound is wired (STYLE.md anti-pattern 1: knobs that do nothing).
#pragma once

#include <atomic>
#include <cstddef>
#include <memory>
#include <vector>

#include "pipeline/error.hpp"

namespace vx::pipeline {

template <class T>
class TokenPool {
public:
    /// @throw vx::Error if n == 0 (a pipeline with no tokens never moves).
    template <class Factory>
    TokenPool(std::size_t n, Factory&& make)
    {
        if (n == 0) throw Error("token pool: need at least one token");
        m_items.reserve(n);
        for (std::size_t i = 0; i < n; ++i) m_items.push_back(make(i));
    }
    explicit TokenPool(std::size_t n) : TokenPool(n, [](std::size_t) { return std::make_unique<T>(); }) {}

    TokenPool(const TokenPool&) = delete;
    TokenPool& operator=(const TokenPool&) = delete;

    std::size_t size() const noexcept { return m_items.size(); }
    T* token(std::size_t i) const noexcept { return m_items[i].get(); }

    /// Bookkeeping only: call when a token leaves the free list / comes back to it.
    void acquired() noexcept
    {
        const std::size_t now = m_inFlight.fetch_add(1, std::memory_order_relaxed) + 1;
        std::size_t peak = m_peak.load(std::memory_order_relaxed);
        while (now > peak && !m_peak.compare_exchange_weak(peak, now, std::memory_order_relaxed)) {}
    }
    void released() noexcept { m_inFlight.fetch_sub(1, std::memory_order_relaxed); }
    std::size_t inFlight() const noexcept { return m_inFlight.load(std::memory_order_relaxed); }
    /// Most tokens out at once since construction or resetPeak().
    std::size_t peakInFlight() const noexcept { return m_peak.load(std::memory_order_relaxed); }
    void resetPeak() noexcept { m_peak.store(inFlight(), std::memory_order_relaxed); }

private:
    std::vector<std::unique_ptr<T>> m_items;
    std::atomic<std::size_t> m_inFlight{0};
    std::atomic<std::size_t> m_peak{0};
};

} // namespace vx::pipeline
