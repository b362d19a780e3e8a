/// @file pipeline/trace.hpp
/// @brief Spans: which stage ran, on which thread, for which item, how long, how many bytes.
///        Host compilers only.
///
/// Each thread appends to its own buffer, so the hot path takes no lock; buffers are
/// registered once per thread under a mutex. collect() and clear() must only run while no
/// span is being recorded (between frames), which is how the pipeline uses them.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

namespace vx::pipeline {
class AtomicFile;
}

namespace vx::pipeline::trace {

struct Span {
    const char* stage;        ///< static string: "read", "map", "partition", "sort", ...
    std::uint64_t startNs;    ///< steady clock, nanoseconds
    std::uint64_t endNs;
    std::int64_t item;        ///< work item (brick) id, or -1
    std::uint64_t bytes;      ///< bytes handled by the span, or 0
    std::uint32_t thread;     ///< dense id of the recording thread
    std::int32_t rank;        ///< MPI rank (0 without MPI)
};

inline std::uint64_t nowNs() noexcept
{
    return std::uint64_t(std::chrono::duration_cast<std::chrono::nanoseconds>(
                             std::chrono::steady_clock::now().time_since_epoch())
                             .count());
}

/// Turns recording on or off for every thread (off: ScopedSpan costs one relaxed load).
void setEnabled(bool on) noexcept;
bool enabled() noexcept;
void setRank(int rank) noexcept;

/// Appends a finished span to the calling thread's buffer (no lock).
void record(const char* stage, std::uint64_t startNs, std::uint64_t endNs, std::int64_t item = -1,
            std::uint64_t bytes = 0);

/// A track that is not a thread (a CUDA stream), shown as its own row named `name`; the same
/// name gives the same track. Track ids do not collide with thread ids.
std::uint32_t namedTrack(const std::string& name);
/// Appends a span to a named track, from any thread. Takes a lock: for spans reported once
/// per batch from a completion thread, not for hot paths.
void recordOnTrack(std::uint32_t track, const char* stage, std::uint64_t startNs, std::uint64_t endNs,
                   std::int64_t item = -1, std::uint64_t bytes = 0);

/// Every span recorded since the last clear(), all threads. Call only when quiescent.
std::vector<Span> collect();
void clear();

/// Ranges for an external profiler around every ScopedSpan (CUDA builds install NVTX push
/// and pop, so Nsight Systems shows the same spans). pipeline/ stays free of CUDA.
using RangePush = void (*)(const char* name);
using RangePop = void (*)();
void setRangeHooks(RangePush push, RangePop pop) noexcept;
namespace detail {
extern std::atomic<RangePush> g_rangePush;
extern std::atomic<RangePop> g_rangePop;
} // namespace detail

/// Records [construction, destruction) as one span of `stage`.
class ScopedSpan {
public:
    explicit ScopedSpan(const char* stage, std::int64_t item = -1, std::uint64_t bytes = 0) noexcept
        : m_stage(stage), m_item(item), m_bytes(bytes), m_start(enabled() ? nowNs() : 0)
    {
        if (RangePush push = detail::g_rangePush.load(std::memory_order_relaxed)) push(stage);
    }
    ~ScopedSpan()
    {
        if (m_start != 0) record(m_stage, m_start, nowNs(), m_item, m_bytes);
        if (RangePop pop = detail::g_rangePop.load(std::memory_order_relaxed)) pop();
    }
    void setBytes(std::uint64_t bytes) noexcept { m_bytes = bytes; }
    ScopedSpan(const ScopedSpan&) = delete;
    ScopedSpan& operator=(const ScopedSpan&) = delete;

private:
    const char* m_stage;
    std::int64_t m_item;
    std::uint64_t m_bytes;
    std::uint64_t m_start;
};

/// Per-stage totals over a set of spans.
struct StageSummary {
    std::string stage;
    std::uint64_t count = 0;
    double totalMs = 0;  ///< sum of span durations (busy time, all threads)
    double meanMs = 0;
    double p50Ms = 0;
    double p95Ms = 0;
    std::uint64_t bytes = 0;
};
/// Stages in order of first appearance.
std::vector<StageSummary> summarize(const std::vector<Span>& spans);
/// The width of a table's stage column: the longest stage name, at least "stage".
int stageColumnWidth(const std::vector<StageSummary>& stages);
/// How many spans every thread (and the named tracks) had recorded at one moment, so that a
/// frame can summarize its own spans without clearing anyone else's.
struct Mark {
    std::vector<std::size_t> threadSpans; ///< per thread buffer, in registration order
    std::size_t trackSpans = 0;
};
/// Call only when quiescent (between frames), as collect().
Mark mark();
/// summarize() of the spans recorded since m, without copying or sorting them. Quiescent only.
std::vector<StageSummary> summarizeSince(const Mark& m);
/// Drops the spans recorded since m. Quiescent only.
void truncate(const Mark& m);

/// Writes `spans` as Chrome trace event JSON (chrome://tracing, ui.perfetto.dev): one
/// complete ("X") event per span with name = stage and args {item, bytes}; pid = rank and
/// tid = thread, each named by metadata events ("rank R", "thread T"; "main" for the thread
/// that recorded `mainStage`). Times are microseconds from `originNs` (0: the earliest
/// span). Written atomically (pipeline/atomic_file.hpp).
/// @throw vx::InputError for an unusable path, vx::Error when the file cannot be written.
void writeChromeTrace(const std::string& path, const std::vector<Span>& spans, std::uint64_t originNs = 0,
                      const char* mainStage = "frame");
/// As above, into file, which the caller commits (with the other outputs of its command).
void writeChromeTrace(AtomicFile& file, const std::vector<Span>& spans, std::uint64_t originNs = 0,
                      const char* mainStage = "frame");

} // namespace vx::pipeline::trace
