#include "stages/render_stats.hpp"

#include <cstdio>
#include <cstring>
#include <type_traits>

#include "pipeline/error.hpp"

namespace vx::stages {
namespace {

template <class T>
constexpr bool kIsVector = false;
template <class T>
constexpr bool kIsVector<std::vector<T>> = true;

/// json[group][key] = value (group "": json[key]).
template <class T>
void put(nlohmann::json& json, const StatInfo& info, const T& value)
{
    if (*info.group) json[info.group][info.key] = value;
    else json[info.key] = value;
}

nlohmann::json countersJson(const RankCounters& c)
{
    nlohmann::json j = nlohmann::json::object();
    forEachCounter([&](const StatInfo& info, const auto& v) { put(j, info, v); }, c);
    return j;
}

nlohmann::json stagesJson(const std::vector<pipeline::trace::StageSummary>& stages, bool percentiles)
{
    nlohmann::json out = nlohmann::json::array();
    for (const auto& st : stages) {
        nlohmann::json s = {{"stage", st.stage}, {"count", st.count}, {"total_ms", st.totalMs}, {"mean_ms", st.meanMs}, {"bytes", st.bytes}};
        if (percentiles) s["p50_ms"] = st.p50Ms, s["p95_ms"] = st.p95Ms;
        out.push_back(std::move(s));
    }
    return out;
}

void mapReduceJson(nlohmann::json& j, const pipeline::MapReduceStats& m)
{
    forEachMapReduceStat([&](const StatInfo& info, const auto& v) { put(j, info, v); }, m);
}

/// "12.5 MB" for bytes (in kB below 0.1 MB, bytes below 1 kB: a small input's figures are not
/// rounded to 0.0), "3.20 ms" for times, the number otherwise.
std::string shown(const StatInfo& info, double v)
{
    char buf[64];
    switch (info.unit) {
    case StatUnit::Bytes:
        if (v < 1e3) std::snprintf(buf, sizeof buf, "%.0f B", v);
        else if (v < 1e5) std::snprintf(buf, sizeof buf, "%.1f kB", v * 1e-3);
        else std::snprintf(buf, sizeof buf, "%.1f MB", v * 1e-6);
        break;
    case StatUnit::Ms: std::snprintf(buf, sizeof buf, "%.2f ms", v); break;
    case StatUnit::Count: std::snprintf(buf, sizeof buf, "%.0f", v); break;
    }
    return buf;
}

/// Appends "label value" pieces to one line per group, in order of first appearance.
class SummaryLines {
public:
    void add(const StatInfo& info, const std::string& piece)
    {
        const std::string group = *info.group ? info.group : "frame";
        for (auto& [g, line] : m_lines)
            if (g == group) {
                line += ", " + piece;
                return;
            }
        m_lines.push_back({group, group + ": " + piece});
    }
    template <class T>
    void addValue(const StatInfo& info, const T& v)
    {
        if constexpr (kIsVector<T>) {
            if (v.size() < 2) return; // one level: the read count says it
            std::string levels;
            char piece[48];
            for (std::size_t k = 0; k < v.size(); ++k) {
                std::snprintf(piece, sizeof piece, "%sL%zu=%lld", k ? " " : "", k, (long long)v[k]);
                levels += piece;
            }
            add(info, std::string(info.label) + " " + levels);
        } else {
            add(info, shown(info, double(v)) + " " + info.label);
        }
    }
    std::string text() const
    {
        std::string out;
        for (const auto& [g, line] : m_lines) out += line + "\n";
        return out;
    }

private:
    std::vector<std::pair<std::string, std::string>> m_lines;
};

/// Flat bytes for the gather.
class Writer {
public:
    template <class T>
    void put(const T& v)
    {
        if constexpr (kIsVector<T>) {
            put(std::uint32_t(v.size()));
            for (const auto& e : v) put(e);
        } else if constexpr (std::is_same_v<T, std::string>) {
            put(std::uint32_t(v.size()));
            const auto* p = reinterpret_cast<const std::byte*>(v.data());
            bytes.insert(bytes.end(), p, p + v.size());
        } else {
            static_assert(std::is_trivially_copyable_v<T>);
            const auto* p = reinterpret_cast<const std::byte*>(&v);
            bytes.insert(bytes.end(), p, p + sizeof(T));
        }
    }
    std::vector<std::byte> bytes;
};

class Reader {
public:
    explicit Reader(const std::vector<std::byte>& b) : m_b(b) {}
    template <class T>
    void get(T& v)
    {
        if constexpr (kIsVector<T>) {
            std::uint32_t n = 0;
            get(n);
            VX_CHECK(n <= m_b.size());
            v.resize(n);
            for (auto& e : v) get(e);
        } else if constexpr (std::is_same_v<T, std::string>) {
            std::uint32_t n = 0;
            get(n);
            VX_CHECK(m_at + n <= m_b.size());
            v.assign(reinterpret_cast<const char*>(m_b.data() + m_at), n);
            m_at += n;
        } else {
            VX_CHECK(m_at + sizeof(T) <= m_b.size());
            std::memcpy(&v, m_b.data() + m_at, sizeof(T));
            m_at += sizeof(T);
        }
    }
    bool done() const noexcept { return m_at == m_b.size(); }

private:
    const std::vector<std::byte>& m_b;
    std::size_t m_at = 0;
};

} // namespace

nlohmann::json statsJson(const RenderStats& s)
{
    nlohmann::json j = countersJson(s);
    forEachPlanFigure([&](const StatInfo& info, const auto& v) { put(j, info, v); }, s);
    j["brick"] = s.brickSize;
    j["value_range"] = {s.valueRange.first, s.valueRange.second};
    j["brick_cache_bytes"] = s.brickCacheBytes;
    j["backend"] = s.backend;
    j["device"] = s.device;
    j["wall_ms"] = s.wallMs;
    mapReduceJson(j, s.mapReduce);
    j["stages"] = stagesJson(s.stages, true);
    j["ranks"] = nlohmann::json::array();
    for (const RankStats& r : s.ranks) j["ranks"].push_back(rankJson(r));
    return j;
}

nlohmann::json rankJson(const RankStats& r)
{
    nlohmann::json rj = countersJson(r.counters);
    rj["rank"] = r.rank;
    rj["wall_ms"] = r.wallMs;
    mapReduceJson(rj, r.mapReduce);
    rj["stages"] = stagesJson(r.stages, false);
    return rj;
}

std::string statsSummary(const RenderStats& s)
{
    SummaryLines lines;
    forEachPlanFigure(
        [&](const StatInfo& info, const auto& v) {
            if (info.key == std::string("total") || v != 0) lines.addValue(info, v);
        },
        s);
    forEachCounter(
        [&](const StatInfo& info, const auto& v) {
            if constexpr (kIsVector<std::decay_t<decltype(v)>>) lines.addValue(info, v);
            else if (v != 0 || std::string(info.group) == "bricks") lines.addValue(info, v);
        },
        static_cast<const RankCounters&>(s));
    std::string out = lines.text();
    if (s.backend == "cuda") out += "backend: " + s.device + "\n";
    char buf[160];
    const int w = pipeline::trace::stageColumnWidth(s.stages);
    std::snprintf(buf, sizeof buf, "%-*s %8s %10s %10s %10s\n", w, "stage", "count", "total ms", "mean ms", "p95 ms");
    out += buf;
    for (const auto& st : s.stages) {
        std::snprintf(buf, sizeof buf, "%-*s %8llu %10.2f %10.3f %10.3f\n", w, st.stage.c_str(), (unsigned long long)st.count,
                      st.totalMs, st.meanMs, st.p95Ms);
        out += buf;
    }
    return out;
}

std::vector<std::byte> packRankStats(const RenderStats& s)
{
    Writer w;
    forEachCounter([&](const StatInfo&, const auto& v) { w.put(v); }, static_cast<const RankCounters&>(s));
    forEachMapReduceStat([&](const StatInfo&, const auto& v) { w.put(v); }, s.mapReduce);
    w.put(s.wallMs);
    w.put(std::uint32_t(s.stages.size()));
    for (const auto& st : s.stages) {
        w.put(st.stage);
        w.put(std::uint64_t(st.count));
        w.put(st.totalMs);
        w.put(std::uint64_t(st.bytes));
    }
    return std::move(w.bytes);
}

RankStats unpackRankStats(const std::vector<std::byte>& bytes, int rank)
{
    Reader in(bytes);
    RankStats r;
    r.rank = rank;
    forEachCounter([&](const StatInfo&, auto& v) { in.get(v); }, r.counters);
    forEachMapReduceStat([&](const StatInfo&, auto& v) { in.get(v); }, r.mapReduce);
    in.get(r.wallMs);
    std::uint32_t n = 0;
    in.get(n);
    for (std::uint32_t k = 0; k < n; ++k) {
        pipeline::trace::StageSummary st;
        std::uint64_t count = 0, stageBytes = 0;
        in.get(st.stage);
        in.get(count);
        in.get(st.totalMs);
        in.get(stageBytes);
        st.count = count;
        st.bytes = stageBytes;
        st.meanMs = count ? st.totalMs / double(count) : 0;
        r.stages.push_back(std::move(st));
    }
    VX_CHECK(in.done());
    return r;
}

void addCounters(RankCounters& into, const RankCounters& add)
{
    forEachCounter(
        [](const StatInfo&, auto& total, const auto& v) {
            if constexpr (kIsVector<std::decay_t<decltype(total)>>) {
                if (total.size() < v.size()) total.resize(v.size(), 0);
                for (std::size_t k = 0; k < v.size(); ++k) total[k] += v[k];
            } else {
                total += v;
            }
        },
        into, add);
}

void addMapReduceStats(pipeline::MapReduceStats& into, const pipeline::MapReduceStats& add)
{
    forEachMapReduceStat([](const StatInfo&, auto& total, const auto& v) { total += v; }, into, add);
}

void mergeRankStats(RenderStats& stats, const std::vector<std::vector<std::byte>>& parts)
{
    stats.ranks.clear();
    RankCounters sum;
    for (std::size_t rank = 0; rank < parts.size(); ++rank) {
        stats.ranks.push_back(unpackRankStats(parts[rank], int(rank)));
        addCounters(sum, stats.ranks.back().counters);
    }
    static_cast<RankCounters&>(stats) = sum;
}

} // namespace vx::stages
