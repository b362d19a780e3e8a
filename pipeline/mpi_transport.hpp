/// @file pipeline/mpi_transport.hpp
/// @brief The MPI transport: fragment batches between ranks, streamed while mapping goes on,
///        and the collectives of one frame (gather to rank 0). Host compilers only; built
///        only with VOXSTREAM_MPI (VX_HAVE_MPI=1).
///
/// Threading: MPI_THREAD_FUNNELED. One thread per process, the "MPI thread", calls
/// MPI_Init_thread, every other MPI function and MPI_Finalize: it is MPI's main thread, so
/// FUNNELED is exact, not stretched. During an exchange it is the communication thread:
///   - send() (any thread, e.g. TBB workers in the partition stage) copies the batch into a
///     send buffer and queues it; at most kMaxInFlightPerDest batches per destination are
///     queued or on the wire, so send() blocks when they are (no unbounded queue: STYLE
///     anti-pattern 1). The MPI thread MPI_Isend()s them and recycles a buffer when its
///     request completes.
///   - it polls MPI_Improbe(ANY_SOURCE, data tag) and MPI_Mrecv()s each batch into a buffer
///     sized from the probe (any --batch size works, no truncation), then hands it to the
///     receiver (MapReduce ingest, which counts keys for the sort) on the same thread.
///   - endExchange() (after the local graph drained: no send() runs any more) lets it send an
///     end-of-stream message to every other rank carrying how many batches went there; the
///     exchange ends when every peer's EOS has arrived, that many batches from each were
///     received, and every send completed.
/// Collectives (gather, allGather, barrier) are posted to the same thread and waited for:
/// they run outside an exchange, in the same order on every rank.
/// Why FUNNELED and not MULTIPLE: Debian's Open MPI provides MULTIPLE, but not every MPI does
/// (or does so fast: many serialize on one lock); one thread calling MPI keeps progress
/// predictable (MPI progresses only inside MPI calls, and this thread is always in one while
/// an exchange is open), needs no locks around MPI, and is portable to any MPI 3 library.
///
/// Frames: each exchange has an epoch carried in its tags (data 2e, EOS 2e+1, e mod 16000), so
/// a fast rank's batches for frame f+1 wait in MPI's queue until this rank reaches f+1.
/// Three communicators duplicated from MPI_COMM_WORLD keep exchange traffic, the frame's
/// collectives and the collective exit (agreeToExit) apart.
///
/// Errors (STYLE habit 4): MPI calls go through VX_MPI_CHECK (MPI_ERRORS_RETURN on our
/// communicators), which throws vx::pipeline::MpiError with the MPI error string, the call
/// and file:line; destructors use the nothrow twin, which logs. An error on the MPI thread
/// (including an exception from the receiver) is rethrown by the next send()/endExchange()
/// or collective on the caller's thread. Faults that end the job (abort) are the driver's.
/// Watchdog: while waiting for peers' EOS, if no message arrives and no send completes for
/// Options::peerTimeoutS (the CLI's --mpi-timeout; default 0 = off, because Open MPI's mpirun
/// already ends the job when a rank dies), endExchange() throws naming the silent ranks.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <exception>
#include <functional>
#include <memory>
#include <mutex>
#include <span>
#include <string>
#include <thread>
#include <vector>

#include "pipeline/error.hpp"
#include "pipeline/transport.hpp"

namespace vx::pipeline {

/// An MPI call failed: its returned code, the MPI error string, the expression and file:line.
class MpiError : public Error {
public:
    MpiError(int code, const std::string& what) : Error(what), m_code(code) {}
    int code() const noexcept { return m_code; }

private:
    int m_code;
};

namespace mpi {
/// Throws MpiError for rc != MPI_SUCCESS (the checked wrapper of every MPI call).
void check(int rc, const char* expr, const char* file, int line);
/// The nothrow twin for destructors and shutdown: logs to stderr, returns rc == MPI_SUCCESS.
bool checkNothrow(int rc, const char* expr, const char* file, int line) noexcept;
} // namespace mpi

#define VX_MPI_CHECK(expr) ::vx::pipeline::mpi::check((expr), #expr, __FILE__, __LINE__)
#define VX_MPI_CHECK_NOTHROW(expr) ::vx::pipeline::mpi::checkNothrow((expr), #expr, __FILE__, __LINE__)

class MpiTransport final : public Transport {
public:
    struct Options {
        std::size_t maxInFlightPerDest = 8; ///< batches queued or on the wire per destination
        double peerTimeoutS = 0;            ///< watchdog (see above); 0: off
    };

    /// Starts the MPI thread, which initializes MPI (MPI_THREAD_FUNNELED).
    /// @throw vx::Error if MPI cannot provide FUNNELED. Construct at most once per process.
    explicit MpiTransport(const Options& options);
    MpiTransport() : MpiTransport(Options{}) {}
    /// Finalizes MPI on the MPI thread (collective: every rank should get here).
    ~MpiTransport() override;
    MpiTransport(const MpiTransport&) = delete;
    MpiTransport& operator=(const MpiTransport&) = delete;

    int rank() const noexcept override { return m_rank; }
    int size() const noexcept override { return m_size; }
    const char* name() const noexcept override { return "mpi"; }

    void beginExchange(Receiver receiver) override;
    /// Thread-safe; blocks while maxInFlightPerDest batches for destRank are outstanding.
    /// @throw MpiError/vx::Error if the exchange failed on the MPI thread.
    void send(int destRank, std::span<const std::byte> batch) override;
    /// Waits for every peer's EOS, their batches and our sends. Called during stack unwinding
    /// (an exception left the graph) it abandons the exchange at once instead: the driver is
    /// about to abort the job. @throw the MPI thread's error, or the watchdog's.
    void endExchange() override;

    std::vector<std::vector<std::byte>> gather(std::span<const std::byte> mine) override;
    std::vector<std::vector<std::byte>> allGather(std::span<const std::byte> mine) override;
    void barrier() override;

    /// Collective exit for an error every rank hit (bad input): true when all ranks called it
    /// within timeoutS (then exit normally), false otherwise (then abort). Never throws.
    bool agreeToExit(double timeoutS) noexcept;
    /// MPI_Abort(MPI_COMM_WORLD, code): ends every rank. Runs on the MPI thread when it
    /// answers within 2 s, else from the caller (MPI_Abort is meant for error paths).
    [[noreturn]] void abort(int code) noexcept;

    /// Thread level MPI_Init_thread provided (>= MPI_THREAD_FUNNELED).
    int threadLevelProvided() const noexcept { return m_provided; }
    std::size_t bytesReceived() const noexcept { return m_bytesReceived.load(); }

private:
    struct Outgoing {
        int dest = 0;
        std::vector<std::byte> bytes;
    };
    struct Task {
        std::function<void()> fn;
        std::exception_ptr error;
        bool done = false;
    };

    void threadMain();
    bool progressExchange(); // one round (true: something moved) of the exchange, on the MPI thread
    void runTask(const std::function<void()>& fn);
    void failExchange(std::exception_ptr e);

    Options m_options;
    int m_rank = 0, m_size = 1, m_provided = 0;
    std::thread m_thread;

    std::mutex m_mutex;
    std::condition_variable m_cv;      // MPI thread: work to do
    std::condition_variable m_doneCv;  // callers: task done, exchange done, space in flight
    bool m_ready = false;
    std::exception_ptr m_initError;
    bool m_stop = false;
    std::deque<std::shared_ptr<Task>> m_tasks;

    // Exchange state shared with callers (under m_mutex).
    bool m_active = false;
    bool m_localDone = false;
    bool m_exchangeDone = false;
    bool m_abandon = false;
    std::exception_ptr m_exchangeError;
    std::uint32_t m_epoch = 0;
    Receiver m_receiver;
    std::deque<Outgoing> m_queue;
    std::vector<std::size_t> m_inFlight;          // per destination: queued + on the wire
    std::vector<std::vector<std::byte>> m_free;   // recycled send buffers

    std::atomic<std::size_t> m_bytesReceived{0};
    std::atomic<int> m_abortCode{-1};

    struct Wire; // MPI-typed state of the MPI thread (requests, communicators)
    std::unique_ptr<Wire> m_wire;
};

} // namespace vx::pipeline
