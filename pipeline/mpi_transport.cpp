#include "pipeline/mpi_transport.hpp"

#include <algorithm>
#include <chrono>
#include <climits>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <utility>

#include <mpi.h>

namespace vx::pipeline {

namespace mpi {

static std::string errorString(int rc)
{
    char text[MPI_MAX_ERROR_STRING];
    int len = 0;
    if (MPI_Error_string(rc, text, &len) != MPI_SUCCESS) return "MPI error " + std::to_string(rc);
    return std::string(text, std::size_t(len));
}

void check(int rc, const char* expr, const char* file, int line)
{
    if (rc == MPI_SUCCESS) return;
    throw MpiError(rc, std::string(expr) + " failed: " + errorString(rc) + " (" + file + ":" + std::to_string(line) + ")");
}

bool checkNothrow(int rc, const char* expr, const char* file, int line) noexcept
{
    if (rc == MPI_SUCCESS) return true;
    try {
        std::fprintf(stderr, "voxstream: %s failed: %s (%s:%d)\n", expr, errorString(rc).c_str(), file, line);
    } catch (...) {
        std::fprintf(stderr, "voxstream: %s failed (%s:%d)\n", expr, file, line);
    }
    return false;
}

} // namespace mpi

namespace {

using Clock = std::chrono::steady_clock;

constexpr int kEpochs = 16000; // tags 0..32000 stay below the smallest MPI_TAG_UB (32767)
int dataTag(std::uint32_t epoch) { return int(2 * (epoch % kEpochs)); }
int eosTag(std::uint32_t epoch) { return int(2 * (epoch % kEpochs) + 1); }

int checkedCount(std::size_t n, const char* what)
{
    if (n > std::size_t(INT_MAX)) throw Error(std::string("mpi transport: ") + what + " over 2 GiB from one rank");
    return int(n);
}

} // namespace

/// What only the MPI thread touches.
struct MpiTransport::Wire {
    MPI_Comm data = MPI_COMM_NULL, coll = MPI_COMM_NULL, exitComm = MPI_COMM_NULL;
    // One exchange, as the MPI thread sees it.
    std::vector<MPI_Request> requests;        // Isends in flight
    std::vector<Outgoing> inFlight;           // their buffers (same index)
    std::vector<std::uint64_t> sentTo;        // data batches sent per peer
    std::vector<std::uint64_t> receivedFrom;  // data batches received per peer
    std::vector<std::int64_t> eosCount;       // -1: EOS not yet received; else batches announced
    std::vector<std::uint64_t> eosPayload;    // Isend buffers of the EOS messages
    std::vector<std::byte> recvBuffer;
    std::uint32_t openEpoch = 0; // the exchange reset() was last called for (epochs start at 1)
    bool eosSent = false;
    int eosReceived = 0;
    Clock::time_point lastProgress;
    std::exception_ptr pendingReceiveError;

    void reset(int size)
    {
        requests.clear();
        inFlight.clear();
        sentTo.assign(std::size_t(size), 0);
        receivedFrom.assign(std::size_t(size), 0);
        eosCount.assign(std::size_t(size), -1);
        eosPayload.assign(std::size_t(size), 0);
        eosSent = false;
        eosReceived = 0;
        lastProgress = Clock::now();
    }
};

MpiTransport::MpiTransport(const Options& options) : m_options(options), m_wire(std::make_unique<Wire>())
{
    VX_CHECK(m_options.peerTimeoutS >= 0); // (a NaN would never fire: the CLI bounds it)
    if (m_options.maxInFlightPerDest == 0) m_options.maxInFlightPerDest = 1;
    m_thread = std::thread([this] { threadMain(); });
    std::unique_lock lock(m_mutex);
    m_doneCv.wait(lock, [&] { return m_ready; });
    if (m_initError) {
        lock.unlock();
        m_thread.join();
        std::rethrow_exception(m_initError);
    }
}

MpiTransport::~MpiTransport()
{
    {
        std::lock_guard lock(m_mutex);
        m_stop = true;
    }
    m_cv.notify_all();
    if (m_thread.joinable()) m_thread.join();
}

void MpiTransport::threadMain()
{
    Wire& w = *m_wire;
    try {
        int provided = 0;
        VX_MPI_CHECK(MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided));
        m_provided = provided;
        if (provided < MPI_THREAD_FUNNELED) throw Error("mpi transport: MPI provides no MPI_THREAD_FUNNELED");
        VX_MPI_CHECK(MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_RETURN));
        VX_MPI_CHECK(MPI_Comm_rank(MPI_COMM_WORLD, &m_rank));
        VX_MPI_CHECK(MPI_Comm_size(MPI_COMM_WORLD, &m_size));
        VX_MPI_CHECK(MPI_Comm_dup(MPI_COMM_WORLD, &w.data));
        VX_MPI_CHECK(MPI_Comm_dup(MPI_COMM_WORLD, &w.coll));
        VX_MPI_CHECK(MPI_Comm_dup(MPI_COMM_WORLD, &w.exitComm));
        m_inFlight.assign(std::size_t(m_size), 0);
    } catch (...) {
        std::lock_guard lock(m_mutex);
        m_initError = std::current_exception();
        m_ready = true;
        m_doneCv.notify_all();
        return;
    }
    {
        std::lock_guard lock(m_mutex);
        m_ready = true;
    }
    m_doneCv.notify_all();

    int idleRounds = 0;
    for (;;) {
        std::shared_ptr<Task> task;
        bool exchange = false;
        {
            std::unique_lock lock(m_mutex);
            m_cv.wait(lock, [&] {
                return m_stop || !m_tasks.empty() || (m_active && !m_exchangeDone) || m_abortCode.load() >= 0;
            });
            if (m_abortCode.load() >= 0) break;
            if (!m_tasks.empty()) {
                task = std::move(m_tasks.front());
                m_tasks.pop_front();
            } else if (m_active && !m_exchangeDone) {
                exchange = true;
            } else if (m_stop) {
                break;
            }
        }
        if (task) {
            try {
                task->fn();
            } catch (...) {
                task->error = std::current_exception();
            }
            {
                std::lock_guard lock(m_mutex);
                task->done = true;
            }
            m_doneCv.notify_all();
            continue;
        }
        if (exchange) {
            bool moved = true;
            try {
                moved = progressExchange();
            } catch (...) {
                failExchange(std::current_exception());
            }
            // Back off when nothing moved: ranks share cores with the mappers.
            if (!moved) {
                ++idleRounds;
                if (idleRounds > 64) std::this_thread::sleep_for(std::chrono::microseconds(idleRounds > 1024 ? 500 : 50));
                else std::this_thread::yield();
            } else {
                idleRounds = 0;
            }
        }
    }
    if (m_abortCode.load() >= 0) {
        MPI_Abort(MPI_COMM_WORLD, m_abortCode.load()); // does not return
        std::_Exit(m_abortCode.load());
    }
    // Orderly shutdown. Requests of an abandoned exchange cannot be waited for: leave them.
    if (!w.requests.empty()) std::fprintf(stderr, "voxstream: rank %d: MPI finalized with sends pending\n", m_rank);
    VX_MPI_CHECK_NOTHROW(MPI_Comm_free(&w.data));
    VX_MPI_CHECK_NOTHROW(MPI_Comm_free(&w.coll));
    VX_MPI_CHECK_NOTHROW(MPI_Comm_free(&w.exitComm));
    VX_MPI_CHECK_NOTHROW(MPI_Finalize());
}

void MpiTransport::failExchange(std::exception_ptr e)
{
    {
        std::lock_guard lock(m_mutex);
        if (!m_exchangeError) m_exchangeError = e;
        m_exchangeDone = true; // the exchange is over for this rank; callers rethrow
    }
    m_doneCv.notify_all();
}

bool MpiTransport::progressExchange()
{
    Wire& w = *m_wire;
    std::uint32_t epoch = 0;
    bool localDone = false;
    std::deque<Outgoing> queued;
    {
        std::lock_guard lock(m_mutex);
        epoch = m_epoch;
        if (w.openEpoch != epoch) { // first round of this exchange
            w.reset(m_size);
            w.openEpoch = epoch;
        }
        if (m_abandon) {
            m_exchangeDone = true;
            m_doneCv.notify_all();
            return true;
        }
        queued.swap(m_queue);
        localDone = m_localDone && queued.empty();
    }
    const Clock::time_point now = Clock::now();
    bool progressed = false;
    // 1. New batches onto the wire.
    for (Outgoing& o : queued) {
        MPI_Request req;
        VX_MPI_CHECK(MPI_Isend(o.bytes.data(), checkedCount(o.bytes.size(), "batch"), MPI_BYTE, o.dest, dataTag(epoch), w.data, &req));
        ++w.sentTo[std::size_t(o.dest)];
        w.requests.push_back(req);
        w.inFlight.push_back(std::move(o));
    }
    // 2. Once the graph drained and every batch is on the wire: end of stream to every peer.
    //    It carries the batch count, so its tag need not be ordered with the data's.
    {
        std::lock_guard lock(m_mutex);
        localDone = m_localDone && m_queue.empty();
    }
    if (localDone && !w.eosSent) {
        for (int p = 0; p < m_size; ++p) {
            if (p == m_rank) continue;
            w.eosPayload[std::size_t(p)] = w.sentTo[std::size_t(p)];
            MPI_Request req;
            VX_MPI_CHECK(MPI_Isend(&w.eosPayload[std::size_t(p)], 1, MPI_UINT64_T, p, eosTag(epoch), w.data, &req));
            w.requests.push_back(req);
            w.inFlight.push_back(Outgoing{-1, {}});
        }
        w.eosSent = true;
    }
    // 3. Completed sends: recycle their buffers, free their in-flight tokens.
    if (!w.requests.empty()) {
        int done = 0;
        std::vector<int> indices(w.requests.size());
        VX_MPI_CHECK(MPI_Testsome(int(w.requests.size()), w.requests.data(), &done, indices.data(), MPI_STATUSES_IGNORE));
        if (done > 0 && done != MPI_UNDEFINED) {
            progressed = true;
            std::lock_guard lock(m_mutex);
            for (int i = 0; i < done; ++i) {
                Outgoing& o = w.inFlight[std::size_t(indices[std::size_t(i)])];
                if (o.dest >= 0) {
                    --m_inFlight[std::size_t(o.dest)];
                    o.bytes.clear();
                    m_free.push_back(std::move(o.bytes));
                }
            }
            std::size_t k = 0; // compact: completed requests are MPI_REQUEST_NULL now
            for (std::size_t i = 0; i < w.requests.size(); ++i)
                if (w.requests[i] != MPI_REQUEST_NULL) {
                    w.requests[k] = w.requests[i];
                    if (k != i) w.inFlight[k] = std::move(w.inFlight[i]);
                    ++k;
                }
            w.requests.resize(k);
            w.inFlight.resize(k);
        }
        if (done > 0) m_doneCv.notify_all();
    }
    // 4. Incoming batches, then end-of-stream messages.
    for (int n = 0; n < 16; ++n) {
        int flag = 0;
        MPI_Message msg;
        MPI_Status st;
        VX_MPI_CHECK(MPI_Improbe(MPI_ANY_SOURCE, dataTag(epoch), w.data, &flag, &msg, &st));
        if (!flag) break;
        int count = 0;
        VX_MPI_CHECK(MPI_Get_count(&st, MPI_BYTE, &count));
        w.recvBuffer.resize(std::size_t(count));
        VX_MPI_CHECK(MPI_Mrecv(w.recvBuffer.data(), count, MPI_BYTE, &msg, MPI_STATUS_IGNORE));
        ++w.receivedFrom[std::size_t(st.MPI_SOURCE)];
        progressed = true;
        m_bytesReceived.fetch_add(std::size_t(count), std::memory_order_relaxed);
        m_receiver(st.MPI_SOURCE, std::span<const std::byte>(w.recvBuffer.data(), std::size_t(count)));
    }
    for (;;) {
        int flag = 0;
        MPI_Message msg;
        MPI_Status st;
        VX_MPI_CHECK(MPI_Improbe(MPI_ANY_SOURCE, eosTag(epoch), w.data, &flag, &msg, &st));
        if (!flag) break;
        std::uint64_t announced = 0;
        VX_MPI_CHECK(MPI_Mrecv(&announced, 1, MPI_UINT64_T, &msg, MPI_STATUS_IGNORE));
        VX_CHECK(w.eosCount[std::size_t(st.MPI_SOURCE)] < 0);
        w.eosCount[std::size_t(st.MPI_SOURCE)] = std::int64_t(announced);
        ++w.eosReceived;
        progressed = true;
    }
    if (progressed) w.lastProgress = now;
    // 5. Done: every peer's EOS and all its batches in, all our sends complete.
    if (w.eosSent && w.requests.empty() && w.eosReceived == m_size - 1) {
        bool all = true;
        for (int p = 0; p < m_size; ++p)
            if (p != m_rank && std::int64_t(w.receivedFrom[std::size_t(p)]) != w.eosCount[std::size_t(p)]) all = false;
        if (all) {
            {
                std::lock_guard lock(m_mutex);
                m_exchangeDone = true;
            }
            m_doneCv.notify_all();
            return true;
        }
    }
    // 6. Watchdog (off by default: mpirun ends the job when a rank dies).
    if (localDone && m_options.peerTimeoutS > 0 &&
        std::chrono::duration<double>(now - w.lastProgress).count() > m_options.peerTimeoutS) {
        std::string silent;
        for (int p = 0; p < m_size; ++p)
            if (p != m_rank && w.eosCount[std::size_t(p)] < 0) {
                if (!silent.empty()) silent += ',';
                silent += std::to_string(p);
            }
        throw Error("mpi transport: rank " + std::to_string(m_rank) + ": no progress for " +
                    std::to_string(int(m_options.peerTimeoutS)) + " s waiting for the end of stream of rank(s) " +
                    (silent.empty() ? std::string("?") : silent));
    }
    return progressed;
}

void MpiTransport::beginExchange(Receiver receiver)
{
    std::lock_guard lock(m_mutex);
    VX_CHECK(!m_active);
    m_receiver = std::move(receiver);
    m_active = true;
    m_localDone = false;
    m_exchangeDone = false;
    m_abandon = false;
    m_exchangeError = nullptr;
    ++m_epoch;
    m_cv.notify_all();
}

void MpiTransport::send(int destRank, std::span<const std::byte> batch)
{
    VX_CHECK(destRank >= 0 && destRank < m_size);
    countSent(batch.size());
    if (destRank == m_rank) { // own rank: straight to the receiver (thread-safe), no copy
        m_receiver(m_rank, batch);
        return;
    }
    std::vector<std::byte> buffer;
    {
        std::unique_lock lock(m_mutex);
        VX_CHECK(m_active && !m_localDone);
        m_doneCv.wait(lock, [&] { return m_inFlight[std::size_t(destRank)] < m_options.maxInFlightPerDest || m_exchangeError; });
        if (m_exchangeError) std::rethrow_exception(m_exchangeError);
        ++m_inFlight[std::size_t(destRank)];
        if (!m_free.empty()) {
            buffer = std::move(m_free.back());
            m_free.pop_back();
        }
    }
    buffer.assign(batch.begin(), batch.end());
    {
        std::lock_guard lock(m_mutex);
        m_queue.push_back(Outgoing{destRank, std::move(buffer)});
    }
    m_cv.notify_all();
}

void MpiTransport::endExchange()
{
    std::unique_lock lock(m_mutex);
    if (!m_active) return;
    if (std::uncaught_exceptions() > 0) {
        // An exception is leaving the graph: the driver aborts the job; do not wait for peers.
        m_abandon = true;
    } else {
        m_localDone = true;
    }
    m_cv.notify_all();
    m_doneCv.wait(lock, [&] { return m_exchangeDone; });
    m_active = false;
    m_receiver = nullptr;
    m_queue.clear();
    std::exception_ptr e = std::exchange(m_exchangeError, nullptr);
    const bool abandoned = m_abandon;
    lock.unlock();
    if (e && !abandoned) std::rethrow_exception(e);
}

void MpiTransport::runTask(const std::function<void()>& fn)
{
    auto task = std::make_shared<Task>();
    task->fn = fn;
    std::unique_lock lock(m_mutex);
    VX_CHECK(!m_active); // collectives run outside an exchange
    m_tasks.push_back(task);
    m_cv.notify_all();
    m_doneCv.wait(lock, [&] { return task->done; });
    if (task->error) std::rethrow_exception(task->error);
}

std::vector<std::vector<std::byte>> MpiTransport::gather(std::span<const std::byte> mine)
{
    std::vector<std::vector<std::byte>> out;
    runTask([&] {
        MPI_Comm comm = m_wire->coll;
        const int n = checkedCount(mine.size(), "gather");
        std::vector<int> counts(m_rank == 0 ? static_cast<std::size_t>(m_size) : 0u), displs;
        VX_MPI_CHECK(MPI_Gather(&n, 1, MPI_INT, counts.data(), 1, MPI_INT, 0, comm));
        std::vector<std::byte> all;
        if (m_rank == 0) {
            displs.resize(std::size_t(m_size));
            std::size_t total = 0;
            for (int r = 0; r < m_size; ++r) {
                displs[std::size_t(r)] = checkedCount(total, "gather");
                total += std::size_t(counts[std::size_t(r)]);
            }
            checkedCount(total, "gather (total)");
            all.resize(total);
        }
        VX_MPI_CHECK(MPI_Gatherv(mine.data(), n, MPI_BYTE, all.data(), counts.data(), displs.data(), MPI_BYTE, 0, comm));
        if (m_rank == 0) {
            out.resize(std::size_t(m_size));
            for (int r = 0; r < m_size; ++r)
                out[std::size_t(r)].assign(all.begin() + displs[std::size_t(r)],
                                           all.begin() + displs[std::size_t(r)] + counts[std::size_t(r)]);
        }
    });
    return out;
}

std::vector<std::vector<std::byte>> MpiTransport::allGather(std::span<const std::byte> mine)
{
    std::vector<std::vector<std::byte>> out;
    runTask([&] {
        MPI_Comm comm = m_wire->coll;
        const int n = checkedCount(mine.size(), "allGather");
        std::vector<int> counts(static_cast<std::size_t>(m_size)), displs(counts.size());
        VX_MPI_CHECK(MPI_Allgather(&n, 1, MPI_INT, counts.data(), 1, MPI_INT, comm));
        std::size_t total = 0;
        for (int r = 0; r < m_size; ++r) {
            displs[std::size_t(r)] = checkedCount(total, "allGather");
            total += std::size_t(counts[std::size_t(r)]);
        }
        checkedCount(total, "allGather (total)");
        std::vector<std::byte> all(total);
        VX_MPI_CHECK(MPI_Allgatherv(mine.data(), n, MPI_BYTE, all.data(), counts.data(), displs.data(), MPI_BYTE, comm));
        out.resize(std::size_t(m_size));
        for (int r = 0; r < m_size; ++r)
            out[std::size_t(r)].assign(all.begin() + displs[std::size_t(r)], all.begin() + displs[std::size_t(r)] + counts[std::size_t(r)]);
    });
    return out;
}

void MpiTransport::barrier()
{
    runTask([&] { VX_MPI_CHECK(MPI_Barrier(m_wire->coll)); });
}

bool MpiTransport::agreeToExit(double timeoutS) noexcept
{
    try {
        bool all = false;
        runTask([&] {
            MPI_Request req;
            VX_MPI_CHECK(MPI_Ibarrier(m_wire->exitComm, &req));
            const Clock::time_point end = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(timeoutS));
            for (;;) {
                int flag = 0;
                VX_MPI_CHECK(MPI_Test(&req, &flag, MPI_STATUS_IGNORE));
                if (flag) {
                    all = true;
                    return;
                }
                if (Clock::now() > end) return; // the request stays pending: the job is aborted next
                std::this_thread::sleep_for(std::chrono::milliseconds(2));
            }
        });
        return all;
    } catch (...) {
        return false;
    }
}

void MpiTransport::abort(int code) noexcept
{
    m_abortCode.store(code < 0 ? 1 : code);
    m_cv.notify_all();
    // The MPI thread aborts as soon as it is between two calls; a blocked one cannot.
    std::this_thread::sleep_for(std::chrono::seconds(2));
    MPI_Abort(MPI_COMM_WORLD, code < 0 ? 1 : code);
    std::_Exit(code);
}

} // namespace vx::pipeline
