// voxstream profile INPUT [render options] --frames N [--orbit DEG] [--trace T.json] [--json OUT.json]
//
// Renders N frames through one stages::Renderer (caches persist across frames, as in an interactive viewer), keeps the
// spans of every frame (render() clears the trace when a frame starts, so they are collected
// after each frame), and reports where the time went: a per-stage table, throughput, bytes
// moved, overlap, per-rank lines under MPI, and optionally the cost of tracing itself.
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/atomic_file.hpp"
#include "pipeline/error.hpp"
#include "pipeline/launch.hpp"
#include "pipeline/trace.hpp"
#include "pipeline/transport.hpp"
#include "stages/render.hpp"
#include "storage/posix_file.hpp"
#include "tools/cli.hpp"
#include "tools/render_args.hpp"

namespace vx::cli {
namespace {

namespace trace = pipeline::trace;

constexpr const char* kFrameStage = "frame"; ///< profile's own span: one per frame, on the calling thread

struct ProfileArgs {
    std::shared_ptr<RenderArgs> render = std::make_shared<RenderArgs>();
    double orbit = 0;
    std::string tracePath, jsonPath, baseline;
    bool overhead = false;
    bool quiet = false;
};

double median(std::vector<double> v)
{
    if (v.empty()) return 0;
    std::sort(v.begin(), v.end());
    const std::size_t n = v.size();
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

double sum(const std::vector<double>& v)
{
    double s = 0;
    for (double x : v) s += x;
    return s;
}

/// Stage names received from other ranks must outlive the spans that point at them.
const char* intern(const std::string& name)
{
    static std::set<std::string> names;
    return names.insert(name).first->c_str();
}

/// A span on the wire: the stage is an index into the sender's name table.
struct WireSpan {
    std::uint64_t startNs, endNs;
    std::int64_t item;
    std::uint64_t bytes;
    std::uint32_t thread;
    std::int32_t rank;
    std::uint32_t stage;
    std::uint32_t pad;
};
static_assert(std::is_trivially_copyable_v<WireSpan> && sizeof(WireSpan) == 48);

/// Every rank's spans on rank 0 (collective; other ranks get an empty vector).
std::vector<trace::Span> gatherSpans(pipeline::Transport& transport, const std::vector<trace::Span>& mine)
{
    if (transport.size() == 1) return mine;
    std::vector<std::string> names;
    std::map<std::string, std::uint32_t> index;
    std::vector<WireSpan> wire;
    wire.reserve(mine.size());
    for (const trace::Span& s : mine) {
        auto [it, inserted] = index.try_emplace(s.stage, std::uint32_t(names.size()));
        if (inserted) names.push_back(s.stage);
        wire.push_back({s.startNs, s.endNs, s.item, s.bytes, s.thread, s.rank, it->second, 0});
    }
    std::string table;
    for (const std::string& n : names) table += n + '\0';
    const auto tables = transport.gather(std::as_bytes(std::span(table.data(), table.size())));
    const auto parts = transport.gather(std::as_bytes(std::span(wire)));
    std::vector<trace::Span> all;
    if (transport.rank() != 0) return all;
    for (std::size_t r = 0; r < parts.size(); ++r) {
        std::vector<const char*> rankNames;
        const char* p = reinterpret_cast<const char*>(tables[r].data());
        for (std::size_t at = 0; at < tables[r].size();) {
            const std::string n(p + at);
            rankNames.push_back(intern(n));
            at += n.size() + 1;
        }
        const std::size_t n = parts[r].size() / sizeof(WireSpan);
        std::vector<WireSpan> in(n);
        std::memcpy(static_cast<void*>(in.data()), parts[r].data(), n * sizeof(WireSpan));
        for (const WireSpan& w : in) {
            VX_CHECK(w.stage < rankNames.size());
            all.push_back({rankNames[w.stage], w.startNs, w.endNs, w.item, w.bytes, w.thread, w.rank});
        }
    }
    std::sort(all.begin(), all.end(), [](const trace::Span& a, const trace::Span& b) { return a.startNs < b.startNs; });
    return all;
}

/// Busy time of each (rank, thread) as the union of its spans (nested spans count once), in ms.
double unionBusyMs(const std::vector<trace::Span>& spans)
{
    std::map<std::pair<std::int32_t, std::uint32_t>, std::vector<std::pair<std::uint64_t, std::uint64_t>>> byTrack;
    for (const trace::Span& s : spans)
        if (std::strcmp(s.stage, kFrameStage) != 0) byTrack[{s.rank, s.thread}].push_back({s.startNs, s.endNs});
    double total = 0;
    for (auto& [track, iv] : byTrack) {
        std::sort(iv.begin(), iv.end());
        std::uint64_t lo = iv[0].first, hi = iv[0].second;
        for (const auto& [a, b] : iv) {
            if (a > hi) {
                total += double(hi - lo);
                lo = a;
            }
            hi = std::max(hi, b);
        }
        total += double(hi - lo);
    }
    return total * 1e-6;
}

struct FrameRecord {
    int frame = 0;
    double azimuth = 0;
    double frameMs = 0; ///< measured around render() by profile
    stages::RenderStats stats;
    std::map<std::string, std::uint64_t> spanCounts; ///< this rank's spans of the frame
};

nlohmann::json frameJson(const FrameRecord& f)
{
    return {{"frame", f.frame},
            {"azimuth", f.azimuth},
            {"frame_ms", f.frameMs},
            {"render_wall_ms", f.stats.wallMs},
            {"stats", stages::statsJson(f.stats)},
            {"span_counts", f.spanCounts}};
}

/// Frames with spans recorded (on) and not (off), interleaved ABBA so that drift on a shared
/// machine falls on both alike. Returns the JSON summary.
nlohmann::json measureOverhead(const storage::VolumeSource& volume, stages::RenderOptions options,
                               pipeline::Transport& transport, int frames, double orbit)
{
    stages::RenderOptions offOptions = options;
    offOptions.recordSpans = false;
    stages::Renderer on(volume, options, transport), off(volume, offOptions, transport);
    std::vector<double> onMs, offMs;
    const auto frame = [&](stages::Renderer& r, int f) {
        stages::CameraOptions cam = options.camera;
        cam.azimuth += orbit * f;
        transport.barrier();
        const std::uint64_t t0 = trace::nowNs();
        stages::RenderResult result = r.render(cam);
        const double ms = double(trace::nowNs() - t0) * 1e-6;
        r.recycle(std::move(result.image));
        trace::clear(); // (spans are not kept here: every frame starts with the buffers as empty)
        return ms;
    };
    frame(on, 0); // warm-up: caches and buffers for both
    frame(off, 0);
    for (int f = 0; f < frames; ++f) {
        if (f % 2 == 0) {
            onMs.push_back(frame(on, f));
            offMs.push_back(frame(off, f));
        } else {
            offMs.push_back(frame(off, f));
            onMs.push_back(frame(on, f));
        }
    }
    trace::clear();
    const double mOn = median(onMs), mOff = median(offMs);
    const double ratio = mOff > 0 ? mOn / mOff : 0;
    const double ratioSum = sum(offMs) > 0 ? sum(onMs) / sum(offMs) : 0;
    return {{"frames", frames},
            {"frame_ms_on", onMs},
            {"frame_ms_off", offMs},
            {"median_ms_on", mOn},
            {"median_ms_off", mOff},
            {"ratio", ratio},
            {"ratio_of_sums", ratioSum},
            {"overhead_pct", (ratio - 1) * 100},
            {"goal_pct", 2.0}};
}

/// What profile takes from a 1-rank profile --json (--baseline).
struct Baseline {
    double medianFrameMs = 0;
    int ranks = 1;
};

/// @throw vx::InputError naming the file for anything but a profile --json's figures.
Baseline readBaseline(const std::string& path)
{
    std::string text;
    try {
        text = storage::posix::readSmallFile(path, 16u << 20, "larger than 16 MiB, not a profile --json");
    } catch (const InputError& e) {
        throw InputError(std::string("--baseline ") + e.what());
    }
    nlohmann::json j;
    try {
        j = nlohmann::json::parse(text);
    } catch (const std::exception& e) {
        throw InputError("--baseline " + path + ": not JSON (" + e.what() + ")");
    }
    const auto bad = [&](const std::string& what) { return InputError("--baseline " + path + ": " + what + " (not a profile --json)"); };
    if (!j.is_object()) throw bad("a JSON " + std::string(j.type_name()) + ", not an object");
    const auto t = j.find("median_frame_ms");
    if (t == j.end()) throw bad("no median_frame_ms");
    if (!t->is_number() || !(t->get<double>() > 0) || !std::isfinite(t->get<double>()))
        throw bad("median_frame_ms is " + printableText(t->dump()) + ", not a positive number of milliseconds");
    Baseline b;
    b.medianFrameMs = t->get<double>();
    if (const auto r = j.find("ranks"); r != j.end()) {
        if (!r->is_number_integer() || r->get<std::int64_t>() < 1 || r->get<std::int64_t>() > (1 << 24))
            throw bad("ranks is " + printableText(r->dump()) + ", not a rank count");
        b.ranks = int(r->get<std::int64_t>());
    }
    return b;
}

int runProfile(const ProfileArgs& p)
{
    const RenderArgs& a = *p.render;
    pipeline::Transport& transport = pipeline::processTransport(transportOptions(a));
    const int rank = transport.rank();
    // The baseline is read first: a bad one is known before --max-error calibrates.
    const Baseline baseline = p.baseline.empty() ? Baseline{} : readBaseline(p.baseline);
    PreparedRender prepared = prepareRender(a, rank, "profile"); // checks a.outputs against the inputs
    const stages::RenderOptions& o = prepared.options;
    const bool jsonToStdout = p.jsonPath == "-";

    // Profile keeps tracing on for the whole run, so render() neither turns it on nor off and
    // the frame spans below land in the same buffers.
    trace::setEnabled(true);
    trace::setRank(rank); // spans say their rank: pid in the merged trace
    const std::uint64_t setupStart = trace::nowNs();
    stages::Renderer renderer(*prepared.volume, o, transport); // value range; CUDA context, streams, atlas
    const double setupMs = double(trace::nowNs() - setupStart) * 1e-6;
    const bool progress = rank == 0 && !p.quiet && isatty(STDERR_FILENO);
    std::vector<trace::Span> spans;
    std::vector<FrameRecord> frames;
    transport.barrier();
    const std::uint64_t loopStart = trace::nowNs();
    for (int f = 0; f < a.frames; ++f) {
        FrameRecord rec;
        rec.frame = f;
        stages::CameraOptions cam = o.camera;
        cam.azimuth = o.camera.azimuth + p.orbit * f;
        rec.azimuth = cam.azimuth;
        const std::uint64_t t0 = trace::nowNs();
        stages::RenderResult result = renderer.render(cam);
        const std::uint64_t t1 = trace::nowNs();
        trace::record(kFrameStage, t0, t1, f);
        rec.frameMs = double(t1 - t0) * 1e-6;
        // Collected and cleared frame by frame, so that every frame records into buffers as
        // empty as the first; times stay absolute.
        std::vector<trace::Span> frameSpans = trace::collect();
        trace::clear();
        for (const trace::Span& s : frameSpans) ++rec.spanCounts[s.stage];
        spans.insert(spans.end(), frameSpans.begin(), frameSpans.end());
        rec.stats = std::move(result.stats);
        renderer.recycle(std::move(result.image)); // as an interactive viewer would reuse its frame buffer
        frames.push_back(std::move(rec));
        if (progress) std::fprintf(stderr, "\rprofile: frame %d/%d (%.1f ms)   ", f + 1, a.frames, frames.back().frameMs);
    }
    const double loopWallMs = double(trace::nowNs() - loopStart) * 1e-6;
    if (progress) std::fprintf(stderr, "\n");
    trace::clear();

    nlohmann::json overhead;
    if (p.overhead) overhead = measureOverhead(*prepared.volume, o, transport, std::max(a.frames, 4), p.orbit);

    const std::vector<trace::Span> all = gatherSpans(transport, spans);
    if (rank != 0) return 0;

    // Written as temporaries now, moved into place together at the end.
    std::optional<pipeline::AtomicFile> traceFile, jsonFile;
    if (!p.tracePath.empty()) {
        traceFile.emplace(p.tracePath);
        trace::writeChromeTrace(*traceFile, all, 0, kFrameStage);
    }

    // ---- figures (rank 0; totals over ranks where RenderStats sums them) ----
    std::vector<double> frameMs;
    std::uint64_t bytesRead = 0, bytesDecoded = 0, bytesAssembled = 0, bytesSent = 0, bytesUploaded = 0;
    std::int64_t samples = 0, fragments = 0;
    for (const FrameRecord& f : frames) {
        frameMs.push_back(f.frameMs);
        const auto& s = f.stats;
        bytesRead += s.io.bytesRead;
        bytesDecoded += s.io.bytesDecoded;
        bytesAssembled += s.bytesAssembled;
        bytesUploaded += s.bytesUploaded;
        samples += s.samples;
        fragments += s.fragments;
        if (s.ranks.empty()) bytesSent += s.mapReduce.bytesSent;
        for (const auto& r : s.ranks) bytesSent += r.mapReduce.bytesSent;
    }
    const double framesMs = sum(frameMs);
    const double medianMs = median(frameMs);
    const double voxels = double(prepared.volume->info().voxelCount());
    std::vector<trace::Span> stageSpans;
    for (const trace::Span& s : all)
        if (std::strcmp(s.stage, kFrameStage) != 0) stageSpans.push_back(s);
    const auto summary = trace::summarize(stageSpans);
    double busyMs = 0;
    for (const auto& st : summary) busyMs += st.totalMs;
    const double unionMs = unionBusyMs(all);
    const int ranks = transport.size();

    nlohmann::json stagesJson = nlohmann::json::array();
    for (const auto& st : summary)
        stagesJson.push_back({{"stage", st.stage}, {"count", st.count}, {"total_ms", st.totalMs}, {"mean_ms", st.meanMs},
                              {"p50_ms", st.p50Ms}, {"p95_ms", st.p95Ms}, {"bytes", st.bytes},
                              {"mb_per_s", st.totalMs > 0 ? double(st.bytes) / (st.totalMs * 1e3) : 0.0}});
    nlohmann::json out = {
        {"input", a.input},
        {"width", a.width},
        {"height", a.height},
        {"mode", a.mode},
        {"step", o.step},
        {"brick", frames.empty() ? o.brickSize : frames.front().stats.brickSize},
        {"threads", stages::workerThreads()}, // (what --threads left of the cores)
        {"ranks", ranks},
        {"transport", pipeline::describeTransport(&transport)},
        {"backend", frames.empty() ? std::string("cpu") : frames.front().stats.backend},
        {"device", frames.empty() ? std::string() : frames.front().stats.device},
        {"resident", prepared.resident},
        {"orbit_deg", p.orbit},
        {"frames", a.frames},
        {"voxels", voxels},
        {"frame_ms", frameMs},
        {"median_frame_ms", medianMs},
        {"frames_total_ms", framesMs},
        {"setup_ms", setupMs},
        {"loop_wall_ms", loopWallMs},
        {"frames_per_s", loopWallMs > 0 ? 1e3 * a.frames / loopWallMs : 0.0},
        {"voxels_per_s", medianMs > 0 ? voxels / (medianMs * 1e-3) : 0.0},
        {"samples_per_s", framesMs > 0 ? double(samples) / (framesMs * 1e-3) : 0.0},
        {"samples", samples},
        {"fragments_per_frame", double(fragments) / a.frames},
        {"bytes", {{"read", bytesRead}, {"decoded", bytesDecoded}, {"assembled", bytesAssembled}, {"uploaded", bytesUploaded}, {"sent", bytesSent}}},
        {"busy_ms", busyMs},
        {"overlap_ratio", framesMs > 0 ? busyMs / (framesMs * ranks) : 0.0},
        {"thread_busy_ms", unionMs},
        {"parallelism", framesMs > 0 ? unionMs / (framesMs * ranks) : 0.0},
        {"stages", stagesJson},
        {"per_frame", nlohmann::json::array()},
    };
    for (const FrameRecord& f : frames) out["per_frame"].push_back(frameJson(f));

    // ---- per rank (MPI): sums over frames of what each rank did ----
    std::vector<stages::RankStats> perRank;
    for (const FrameRecord& f : frames) {
        if (perRank.size() < f.stats.ranks.size()) perRank.resize(f.stats.ranks.size());
        for (std::size_t r = 0; r < f.stats.ranks.size(); ++r) {
            const stages::RankStats& in = f.stats.ranks[r];
            stages::RankStats& acc = perRank[r];
            acc.rank = in.rank;
            stages::addCounters(acc.counters, in.counters);
            stages::addMapReduceStats(acc.mapReduce, in.mapReduce);
            acc.wallMs += in.wallMs;
        }
    }
    if (!perRank.empty()) {
        std::map<int, double> busyByRank;
        for (const trace::Span& s : stageSpans) busyByRank[s.rank] += double(s.endNs - s.startNs) * 1e-6;
        nlohmann::json rj = nlohmann::json::array();
        for (const auto& r : perRank) {
            nlohmann::json one = stages::rankJson(r);
            one.erase("stages"); // (the whole run's stages per rank: busy_ms and the trace)
            one["busy_ms"] = busyByRank[r.rank];
            rj.push_back(std::move(one));
        }
        out["per_rank"] = rj;
    }
    if (!p.baseline.empty()) {
        const double t1 = baseline.medianFrameMs;
        out["baseline"] = {{"path", p.baseline}, {"median_frame_ms", t1}, {"ranks", baseline.ranks}};
        out["parallel_efficiency"] = medianMs > 0 ? t1 / (ranks * medianMs) : 0.0;
        out["speedup"] = medianMs > 0 ? t1 / medianMs : 0.0;
    }
    if (!overhead.is_null()) out["tracing_overhead"] = overhead;

    if (!p.jsonPath.empty() && !jsonToStdout) {
        jsonFile.emplace(p.jsonPath);
        jsonFile->write(out.dump(2) + "\n");
    }
    pipeline::commitAll({traceFile ? &*traceFile : nullptr, jsonFile ? &*jsonFile : nullptr});

    // ---- the table ----
    if (!p.quiet && !jsonToStdout) {
        std::printf("%s: %d frames, %dx%d %s, brick %d, %d rank%s, orbit %g deg/frame\n", a.input.c_str(), a.frames, a.width,
                    a.height, a.mode.c_str(), frames.empty() ? o.brickSize : frames.front().stats.brickSize, ranks, ranks == 1 ? "" : "s", p.orbit);
        const int w = trace::stageColumnWidth(summary);
        std::printf("%-*s %8s %10s %9s %9s %9s %10s\n", w, "stage", "count", "total ms", "mean ms", "p50 ms", "p95 ms", "MB/s");
        for (const auto& st : stagesJson)
            std::printf("%-*s %8llu %10.2f %9.3f %9.3f %9.3f %10.1f\n", w, st["stage"].get<std::string>().c_str(),
                        (unsigned long long)st["count"].get<std::uint64_t>(), st["total_ms"].get<double>(),
                        st["mean_ms"].get<double>(), st["p50_ms"].get<double>(), st["p95_ms"].get<double>(),
                        st["mb_per_s"].get<double>());
        std::printf("frames: median %.2f ms, first %.2f ms, total %.1f ms (loop wall %.1f ms), %.2f frames/s; set-up %.1f ms\n", medianMs,
                    frameMs.empty() ? 0.0 : frameMs.front(), framesMs, loopWallMs, out["frames_per_s"].get<double>(), setupMs);
        std::printf("throughput: %.1f Mvoxels/s (dataset voxels / median frame), %.1f Msamples/s, %.0f fragments/frame\n",
                    out["voxels_per_s"].get<double>() * 1e-6, out["samples_per_s"].get<double>() * 1e-6,
                    out["fragments_per_frame"].get<double>());
        std::printf("bytes: %.1f MB read, %.1f MB decoded, %.1f MB assembled, %.1f MB sent\n", double(bytesRead) * 1e-6,
                    double(bytesDecoded) * 1e-6, double(bytesAssembled) * 1e-6, double(bytesSent) * 1e-6);
        std::printf("overlap: %.2f (stage busy %.1f ms / frame wall %.1f ms%s); threads busy %.2f (nested spans once)\n",
                    out["overlap_ratio"].get<double>(), busyMs, framesMs * ranks, ranks > 1 ? " x ranks" : "",
                    out["parallelism"].get<double>());
        for (const auto& r : perRank)
            std::printf("rank %d: %lld bricks cast, %.1f Msamples, %llu fragments (%llu sent), %.1f MB sent, map %.1f ms, "
                        "exchange %.1f ms, sort %.1f ms, reduce %.1f ms, wall %.1f ms\n",
                        r.rank, (long long)r.counters.bricksCast, double(r.counters.samples) * 1e-6,
                        (unsigned long long)r.mapReduce.valuesEmitted, (unsigned long long)r.mapReduce.valuesSent,
                        double(r.mapReduce.bytesSent) * 1e-6, r.mapReduce.mapPhaseMs, r.mapReduce.exchangeMs, r.mapReduce.sortMs,
                        r.mapReduce.reduceMs, r.wallMs);
        if (out.contains("parallel_efficiency"))
            std::printf("parallel efficiency: %.2f (T1 %.2f ms / (%d x %.2f ms))\n", out["parallel_efficiency"].get<double>(),
                        out["baseline"]["median_frame_ms"].get<double>(), ranks, medianMs);
        if (!overhead.is_null())
            std::printf("tracing overhead: %+.2f %% (median %.2f ms traced vs %.2f ms untraced, %d frames each; goal < 2 %%)\n",
                        overhead["overhead_pct"].get<double>(), overhead["median_ms_on"].get<double>(),
                        overhead["median_ms_off"].get<double>(), overhead["frames"].get<int>());
        if (!p.tracePath.empty()) std::printf("trace: %s (%zu spans; open in ui.perfetto.dev or chrome://tracing)\n", p.tracePath.c_str(), all.size());
    }
    if (jsonToStdout) std::cout << out.dump(2) << "\n" << std::flush;
    return 0;
}

} // namespace

Runner addProfile(CLI::App& app)
{
    auto args = std::make_shared<ProfileArgs>();
    args->render->frames = 10;
    CLI::App* cmd = app.add_subcommand("profile", "Render frames and report where the time goes (per-stage table, Chrome trace)");
    addRenderOptions(cmd, args->render);
    cmd->add_option("--frames", args->render->frames, "frames to render through one renderer")
        ->check(CLI::Range(1, 100000))
        ->capture_default_str();
    cmd->add_option("--orbit", args->orbit, "degrees the azimuth advances per frame")->capture_default_str();
    cmd->add_option("--trace", args->tracePath, "write every span as Chrome trace JSON (Perfetto, chrome://tracing)");
    cmd->add_option("--json", args->jsonPath, "write the table and figures as JSON to FILE (-: to stdout, instead of the table)")
        ->type_name("FILE");
    cmd->add_option("--baseline", args->baseline, "a 1-rank profile --json: report parallel efficiency T1 / (N x TN)");
    cmd->add_flag("--overhead", args->overhead, "also render max(N, 4) frames with and without tracing, interleaved, and report the ratio");
    cmd->add_flag("-q,--quiet", args->quiet, "print nothing (use with --json)");
    return [args] {
        args->render->outputs = {args->tracePath};
        if (args->jsonPath != "-") args->render->outputs.push_back(args->jsonPath); // (-: stdout)
        args->render->otherInputs = {args->baseline};
        return runProfile(*args);
    };
}

} // namespace vx::cli
