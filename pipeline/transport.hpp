/// @file pipeline/transport.hpp
/// @brief How values reach the rank that reduces them: the coarse seam between the in-process
///        queue and MPI (STYLE.md habit 11: a virtual base only at rarely called seams).
///        Host compilers only.
///
/// One exchange per MapReduce run: beginExchange() installs the receiver, send() streams
/// batches while mapping goes on, endExchange() returns once every batch addressed to this
/// rank (from every rank) has been handed to the receiver and every send has completed.
#pragma once

#include <atomic>
#include <cstddef>
#include <functional>
#include <span>
#include <vector>

namespace vx::pipeline {

class Transport {
public:
    /// Called with each incoming batch, possibly from a transport thread; the bytes are valid
    /// only during the call.
    using Receiver = std::function<void(int sourceRank, std::span<const std::byte> batch)>;

    virtual ~Transport() = default;
    virtual int rank() const noexcept = 0;
    virtual int size() const noexcept = 0;
    virtual const char* name() const noexcept = 0;

    virtual void beginExchange(Receiver receiver) = 0;
    /// Thread-safe. Copies the bytes (or waits until a send buffer is free); never drops.
    virtual void send(int destRank, std::span<const std::byte> batch) = 0;
    virtual void endExchange() = 0;

    /// Root 0 receives every rank's bytes (index = rank); other ranks get an empty vector.
    virtual std::vector<std::vector<std::byte>> gather(std::span<const std::byte> mine) = 0;
    /// Every rank receives every rank's bytes (index = rank).
    virtual std::vector<std::vector<std::byte>> allGather(std::span<const std::byte> mine) = 0;
    virtual void barrier() = 0;

    /// Bytes and batches handed to send() since construction (own rank included).
    std::size_t bytesSent() const noexcept { return m_bytesSent.load(); }
    std::size_t batchesSent() const noexcept { return m_batchesSent.load(); }

protected:
    void countSent(std::size_t bytes) noexcept
    {
        m_bytesSent.fetch_add(bytes, std::memory_order_relaxed);
        m_batchesSent.fetch_add(1, std::memory_order_relaxed);
    }

private:
    std::atomic<std::size_t> m_bytesSent{0};
    std::atomic<std::size_t> m_batchesSent{0};
};

/// One rank, no MPI: every batch goes straight to the receiver, collectives are copies.
class LocalTransport final : public Transport {
public:
    int rank() const noexcept override { return 0; }
    int size() const noexcept override { return 1; }
    const char* name() const noexcept override { return "local"; }
    void beginExchange(Receiver receiver) override { m_receiver = std::move(receiver); }
    void send(int destRank, std::span<const std::byte> batch) override;
    void endExchange() override { m_receiver = nullptr; }
    std::vector<std::vector<std::byte>> gather(std::span<const std::byte> mine) override
    {
        return {std::vector<std::byte>(mine.begin(), mine.end())};
    }
    std::vector<std::vector<std::byte>> allGather(std::span<const std::byte> mine) override { return gather(mine); }
    void barrier() override {}

private:
    Receiver m_receiver;
};

} // namespace vx::pipeline
