#include "pipeline/trace.hpp"

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstring>
#include <limits>
#include <memory>
#include <mutex>
#include <set>
#include <utility>

#include "pipeline/atomic_file.hpp"
#include "pipeline/error.hpp"

namespace vx::pipeline::trace {
namespace {

struct ThreadBuffer {
    std::uint32_t thread = 0;
    std::vector<Span> spans;
};

constexpr std::uint32_t kTrackBase = 1u << 20; // named tracks: ids past any thread's

struct Registry {
    std::mutex mutex;
    std::vector<std::unique_ptr<ThreadBuffer>> buffers; // never shrinks: threads keep pointers
    std::vector<std::string> trackNames;                // track kTrackBase + i
    std::vector<Span> trackSpans;
};

Registry& registry()
{
    static Registry r;
    return r;
}

std::atomic<bool> g_enabled{false};
std::atomic<int> g_rank{0};

ThreadBuffer& localBuffer()
{
    thread_local ThreadBuffer* buffer = [] {
        Registry& r = registry();
        std::lock_guard lock(r.mutex);
        r.buffers.push_back(std::make_unique<ThreadBuffer>());
        r.buffers.back()->thread = std::uint32_t(r.buffers.size() - 1);
        r.buffers.back()->spans.reserve(4096);
        return r.buffers.back().get();
    }();
    return *buffer;
}

/// The q-quantile, interpolated between neighbours as over the sorted values; selects rather
/// than sorts (values are reordered).
double percentile(std::vector<double>& values, double q)
{
    if (values.empty()) return 0;
    const double pos = q * double(values.size() - 1);
    const std::size_t lo = std::size_t(pos);
    std::nth_element(values.begin(), values.begin() + std::ptrdiff_t(lo), values.end());
    const double a = values[lo];
    const double b = lo + 1 < values.size() ? *std::min_element(values.begin() + std::ptrdiff_t(lo) + 1, values.end()) : a;
    return a + (b - a) * (pos - double(lo));
}

} // namespace

namespace detail {
std::atomic<RangePush> g_rangePush{nullptr};
std::atomic<RangePop> g_rangePop{nullptr};
} // namespace detail

void setRangeHooks(RangePush push, RangePop pop) noexcept
{
    // Pop first and push last, so that a span never sees a push without its pop.
    detail::g_rangePop.store(pop, std::memory_order_relaxed);
    detail::g_rangePush.store(push, std::memory_order_relaxed);
}

void setEnabled(bool on) noexcept { g_enabled.store(on, std::memory_order_relaxed); }
bool enabled() noexcept { return g_enabled.load(std::memory_order_relaxed); }
void setRank(int rank) noexcept { g_rank.store(rank, std::memory_order_relaxed); }

void record(const char* stage, std::uint64_t startNs, std::uint64_t endNs, std::int64_t item, std::uint64_t bytes)
{
    if (!enabled()) return;
    ThreadBuffer& b = localBuffer();
    b.spans.push_back(Span{stage, startNs, endNs, item, bytes, b.thread, g_rank.load(std::memory_order_relaxed)});
}

std::uint32_t namedTrack(const std::string& name)
{
    Registry& r = registry();
    std::lock_guard lock(r.mutex);
    for (std::size_t i = 0; i < r.trackNames.size(); ++i)
        if (r.trackNames[i] == name) return kTrackBase + std::uint32_t(i);
    r.trackNames.push_back(name);
    return kTrackBase + std::uint32_t(r.trackNames.size() - 1);
}

void recordOnTrack(std::uint32_t track, const char* stage, std::uint64_t startNs, std::uint64_t endNs, std::int64_t item,
                   std::uint64_t bytes)
{
    if (!enabled()) return;
    Registry& r = registry();
    std::lock_guard lock(r.mutex);
    r.trackSpans.push_back(Span{stage, startNs, endNs, item, bytes, track, g_rank.load(std::memory_order_relaxed)});
}

std::vector<Span> collect()
{
    Registry& r = registry();
    std::lock_guard lock(r.mutex);
    std::vector<Span> all;
    for (const auto& b : r.buffers) all.insert(all.end(), b->spans.begin(), b->spans.end());
    all.insert(all.end(), r.trackSpans.begin(), r.trackSpans.end());
    std::sort(all.begin(), all.end(), [](const Span& a, const Span& b) { return a.startNs < b.startNs; });
    return all;
}

void clear()
{
    Registry& r = registry();
    std::lock_guard lock(r.mutex);
    for (auto& b : r.buffers) b->spans.clear();
    r.trackSpans.clear();
}

namespace {

/// Durations per stage. Stage names are string literals, so spans of one call site share a
/// pointer: entries are found by pointer (the last one first) and merged by content only on a
/// pointer not seen yet: a first frame of a large volume has tens of thousands of spans, and a
/// string-keyed map (or copying and sorting them) would cost the frame milliseconds.
class StageTable {
public:
    void add(const Span& s)
    {
        Entry& e = entryFor(s.stage);
        e.durations.push_back(double(s.endNs - s.startNs) * 1e-6);
        e.bytes += s.bytes;
        e.firstNs = std::min(e.firstNs, s.startNs);
    }

    /// Stages in order of their first span's start.
    std::vector<StageSummary> finish()
    {
        std::stable_sort(m_entries.begin(), m_entries.end(), [](const Entry& a, const Entry& b) { return a.firstNs < b.firstNs; });
        std::vector<StageSummary> out;
        for (Entry& e : m_entries) {
            std::vector<double>& d = e.durations;
            StageSummary s;
            s.stage = e.stage;
            s.count = d.size();
            for (double v : d) s.totalMs += v;
            s.meanMs = s.totalMs / double(d.size());
            s.p50Ms = percentile(d, 0.5);
            s.p95Ms = percentile(d, 0.95);
            s.bytes = e.bytes;
            out.push_back(std::move(s));
        }
        return out;
    }

private:
    struct Entry {
        const char* stage = nullptr;
        std::uint64_t firstNs = std::numeric_limits<std::uint64_t>::max();
        std::vector<double> durations;
        std::uint64_t bytes = 0;
    };

    Entry& entryFor(const char* stage)
    {
        if (stage == m_lastName) return m_entries[m_lastEntry];
        std::size_t found = m_entries.size();
        for (const auto& [name, entry] : m_names)
            if (name == stage) found = entry;
        if (found == m_entries.size()) {
            for (std::size_t i = 0; i < m_entries.size() && found == m_entries.size(); ++i)
                if (std::strcmp(m_entries[i].stage, stage) == 0) found = i;
            if (found == m_entries.size()) m_entries.emplace_back().stage = stage;
            m_names.emplace_back(stage, found);
        }
        m_lastName = stage;
        m_lastEntry = found;
        return m_entries[found];
    }

    std::vector<Entry> m_entries;
    std::vector<std::pair<const char*, std::size_t>> m_names; ///< every name pointer seen, with its entry
    const char* m_lastName = nullptr;
    std::size_t m_lastEntry = 0;
};

} // namespace

int stageColumnWidth(const std::vector<StageSummary>& stages)
{
    std::size_t w = 5; // "stage"
    for (const StageSummary& st : stages) w = std::max(w, st.stage.size());
    return int(std::min<std::size_t>(w, 64));
}

std::vector<StageSummary> summarize(const std::vector<Span>& spans)
{
    StageTable table;
    for (const Span& s : spans) table.add(s);
    return table.finish();
}

Mark mark()
{
    Registry& r = registry();
    std::lock_guard lock(r.mutex);
    Mark m;
    for (const auto& b : r.buffers) m.threadSpans.push_back(b->spans.size());
    m.trackSpans = r.trackSpans.size();
    return m;
}

namespace {

/// The spans of buffer i recorded after mark m (a thread registered after the mark: all).
std::size_t firstAfter(const Mark& m, std::size_t i, std::size_t size)
{
    return std::min(size, i < m.threadSpans.size() ? m.threadSpans[i] : std::size_t(0));
}

} // namespace

std::vector<StageSummary> summarizeSince(const Mark& m)
{
    Registry& r = registry();
    std::lock_guard lock(r.mutex);
    StageTable table;
    for (std::size_t i = 0; i < r.buffers.size(); ++i) {
        const std::vector<Span>& spans = r.buffers[i]->spans;
        for (std::size_t k = firstAfter(m, i, spans.size()); k < spans.size(); ++k) table.add(spans[k]);
    }
    for (std::size_t k = std::min(m.trackSpans, r.trackSpans.size()); k < r.trackSpans.size(); ++k) table.add(r.trackSpans[k]);
    return table.finish();
}

void truncate(const Mark& m)
{
    Registry& r = registry();
    std::lock_guard lock(r.mutex);
    for (std::size_t i = 0; i < r.buffers.size(); ++i) {
        std::vector<Span>& spans = r.buffers[i]->spans;
        spans.resize(firstAfter(m, i, spans.size()));
    }
    r.trackSpans.resize(std::min(m.trackSpans, r.trackSpans.size()));
}

namespace {

/// Stage names are identifiers today; escape anyway so that the file stays valid JSON.
std::string jsonString(const char* text)
{
    std::string out = "\"";
    for (const char* c = text; *c; ++c) {
        const unsigned char u = static_cast<unsigned char>(*c);
        if (u == '"' || u == '\\') out += '\\', out += char(u);
        else if (u < 0x20) {
            char buf[8];
            std::snprintf(buf, sizeof buf, "\\u%04x", u);
            out += buf;
        } else out += char(u);
    }
    return out + "\"";
}

} // namespace

void writeChromeTrace(AtomicFile& file, const std::vector<Span>& spans, std::uint64_t originNs, const char* mainStage)
{
    if (originNs == 0 && !spans.empty()) {
        originNs = spans.front().startNs;
        for (const Span& s : spans) originNs = std::min(originNs, s.startNs);
    }
    std::set<std::pair<std::int32_t, std::uint32_t>> tracks;
    std::set<std::pair<std::int32_t, std::uint32_t>> mainTracks;
    const std::string mainName = mainStage ? mainStage : "";
    for (const Span& s : spans) {
        tracks.insert({s.rank, s.thread});
        if (!mainName.empty() && mainName == s.stage) mainTracks.insert({s.rank, s.thread});
    }
    file.stream(); // buffered: one event is one small write
    file.write("{\"displayTimeUnit\":\"ms\",\"traceEvents\":[\n");
    bool first = true;
    const auto event = [&](const std::string& text) {
        if (!first) file.write(",\n");
        first = false;
        file.write(text);
    };
    std::set<std::int32_t> ranks;
    for (const auto& [rank, thread] : tracks) {
        const std::string pid = std::to_string(rank);
        if (ranks.insert(rank).second) {
            event("{\"name\":\"process_name\",\"ph\":\"M\",\"pid\":" + pid + ",\"tid\":0,\"args\":{\"name\":\"rank " + pid + "\"}}");
            event("{\"name\":\"process_sort_index\",\"ph\":\"M\",\"pid\":" + pid + ",\"tid\":0,\"args\":{\"sort_index\":" + pid + "}}");
        }
        const bool isMain = mainTracks.count({rank, thread}) != 0;
        std::string name = std::string(isMain ? "main" : "thread") + " " + std::to_string(thread);
        if (thread >= kTrackBase) {
            Registry& r = registry();
            std::lock_guard lock(r.mutex);
            if (thread - kTrackBase < r.trackNames.size()) name = r.trackNames[thread - kTrackBase];
        }
        const std::string tid = std::to_string(thread);
        event("{\"name\":\"thread_name\",\"ph\":\"M\",\"pid\":" + pid + ",\"tid\":" + tid + ",\"args\":{\"name\":" +
              jsonString(name.c_str()) + "}}");
        event("{\"name\":\"thread_sort_index\",\"ph\":\"M\",\"pid\":" + pid + ",\"tid\":" + tid +
              ",\"args\":{\"sort_index\":" + std::to_string(isMain ? -1 : std::int64_t(thread)) + "}}");
    }
    char buf[96];
    for (const Span& s : spans) {
        const double ts = (double(s.startNs) - double(originNs)) * 1e-3;
        const double dur = double(s.endNs - s.startNs) * 1e-3;
        std::snprintf(buf, sizeof buf, "\"ts\":%.3f,\"dur\":%.3f", ts, dur);
        event("{\"name\":" + jsonString(s.stage) + ",\"cat\":\"voxstream\",\"ph\":\"X\"," + buf + ",\"pid\":" +
              std::to_string(s.rank) + ",\"tid\":" + std::to_string(s.thread) + ",\"args\":{\"item\":" + std::to_string(s.item) +
              ",\"bytes\":" + std::to_string(s.bytes) + "}}");
    }
    file.write("\n]}\n");
}

void writeChromeTrace(const std::string& path, const std::vector<Span>& spans, std::uint64_t originNs, const char* mainStage)
{
    AtomicFile file(path);
    writeChromeTrace(file, spans, originNs, mainStage);
    file.commit();
}

} // namespace vx::pipeline::trace
