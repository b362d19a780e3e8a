// Stage summaries: over the spans recorded since a mark (what render() reports per frame) and
// over a collected span list (what profile reports) they must agree, stage by stage, with totals,
// counts, percentiles and bytes worked out here from the spans themselves.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include "pipeline/trace.hpp"

using namespace vx::pipeline;

TEST_CASE("Stage summaries since a mark equal those over collected spans and the definitions")
{
    //! summarizeSince(mark) (what one frame reports) must leave out the spans recorded before
    //! the mark, whoever recorded them, and truncate(mark) must drop exactly the later ones.
    trace::setEnabled(true);
    trace::clear();
    std::thread([] { trace::record("before-mark", 1, 2); }).join();
    trace::record("before-mark", 3, 5);
    const trace::Mark mark = trace::mark();
    // Names from different pointers with the same text are one stage (string literals of two
    // translation units need not share an address).
    static const std::string copyOfDecode = "decode";
    const char* names[] = {"read", "decode", "check", copyOfDecode.c_str()};
    std::vector<std::thread> threads;
    for (int t = 0; t < 4; ++t)
        threads.emplace_back([&, t] {
            for (int i = 0; i < 500; ++i) {
                const std::uint64_t start = 1000 + std::uint64_t(i) * 37 + std::uint64_t(t);
                trace::record(names[(i + t) % 4], start, start + std::uint64_t(1 + (i * 7919 + t) % 1000), i, std::uint64_t(i % 3));
            }
        });
    for (auto& th : threads) th.join();
    const std::uint32_t track = trace::namedTrack("test stream");
    trace::recordOnTrack(track, "upload", 10, 20, -1, 5);

    std::vector<trace::Span> spans = trace::collect();
    std::erase_if(spans, [](const trace::Span& s) { return std::string(s.stage) == "before-mark"; });
    const std::vector<trace::StageSummary> recorded = trace::summarizeSince(mark), collected = trace::summarize(spans);
    trace::truncate(mark);
    const std::vector<trace::Span> left = trace::collect();
    trace::setEnabled(false);
    trace::clear();
    CHECK(left.size() == 2);
    for (const trace::Span& s : left) CHECK(std::string(s.stage) == "before-mark");

    std::map<std::string, std::vector<double>> durations;
    std::map<std::string, std::uint64_t> bytes;
    std::vector<std::string> order; // by first start (collect() sorts by start)
    for (const trace::Span& s : spans) {
        if (!durations.count(s.stage)) order.push_back(s.stage);
        durations[s.stage].push_back(double(s.endNs - s.startNs) * 1e-6);
        bytes[s.stage] += s.bytes;
    }
    REQUIRE(order.size() == 4); // upload, read, decode, check
    CHECK(order.front() == "upload");
    for (const auto* summary : {&recorded, &collected}) {
        REQUIRE(summary->size() == order.size());
        for (std::size_t k = 0; k < order.size(); ++k) {
            const trace::StageSummary& s = (*summary)[k];
            CAPTURE(s.stage);
            CHECK(s.stage == order[k]);
            std::vector<double> d = durations[s.stage];
            std::sort(d.begin(), d.end());
            double total = 0;
            for (double v : d) total += v;
            const auto percentile = [&](double q) {
                const double pos = q * double(d.size() - 1);
                const std::size_t lo = std::size_t(pos), hi = std::min(lo + 1, d.size() - 1);
                return d[lo] + (d[hi] - d[lo]) * (pos - double(lo));
            };
            CHECK(s.count == d.size());
            CHECK(s.totalMs == doctest::Approx(total).epsilon(1e-12));
            CHECK(s.meanMs == doctest::Approx(total / double(d.size())).epsilon(1e-12));
            CHECK(s.p50Ms == doctest::Approx(percentile(0.5)).epsilon(1e-12));
            CHECK(s.p95Ms == doctest::Approx(percentile(0.95)).epsilon(1e-12));
            CHECK(s.bytes == bytes[s.stage]);
        }
    }
    CHECK(durations["decode"].size() == 1000); // both pointers
}
