// voxstream render INPUT -o IMAGE [options]
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <algorithm>
#include <vector>
#include <memory>
#include <optional>

#include <nlohmann/json.hpp>
#include <tbb/global_control.h>

#include "pipeline/error.hpp"
#include "pipeline/launch.hpp"
#include "pipeline/transport.hpp"
#include "stages/image_io.hpp"
#include "storage/progress.hpp"
#include "stages/reference.hpp"
#include "stages/render.hpp"
#include "stages/transfer_function.hpp"
#include "storage/brick_store.hpp"
#include "storage/dtype.hpp"
#include "storage/store_reader.hpp"
#include "storage/volume.hpp"
#include "tools/cli.hpp"
#include "tools/render_args.hpp"

namespace vx::cli {
namespace {

namespace fs = std::filesystem;

double median(std::vector<double> v)
{
    if (v.empty()) return 0;
    std::sort(v.begin(), v.end());
    const std::size_t n = v.size();
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/// Per-rank part of the stats (RenderStats::ranks, rank 0 of a multi-rank run).
nlohmann::json ranksJson(const stages::RenderStats& s)
{
    nlohmann::json out = nlohmann::json::array();
    for (const auto& r : s.ranks) {
        nlohmann::json stagesJson = nlohmann::json::object();
        for (const auto& st : r.stages)
            stagesJson[st.stage] = {{"count", st.count}, {"total_ms", st.totalMs}, {"bytes", st.bytes}};
        out.push_back({{"rank", r.rank},
                       {"bricks_assigned", r.bricksAssigned},
                       {"bricks_cast", r.bricksCast},
                       {"samples", r.samples},
                       {"fragments_produced", r.fragmentsProduced},
                       {"fragments_kept", r.fragmentsKept},
                       {"fragments_sent", r.fragmentsSent},
                       {"fragments_received", r.fragmentsReceived},
                       {"bytes_sent", r.bytesSent},
                       {"bytes_received", r.bytesReceived},
                       {"batches_sent", r.batchesSent},
                       {"bytes_read", r.bytesRead},
                       {"wall_ms", r.wallMs},
                       {"map_phase_ms", r.mapPhaseMs},
                       {"exchange_ms", r.exchangeMs},
                       {"sort_ms", r.sortMs},
                       {"reduce_ms", r.reduceMs},
                       {"stages", stagesJson}});
    }
    return out;
}

nlohmann::json statsJson(const RenderArgs& a, const stages::RenderStats& s, const std::vector<double>& frameMs, bool resident)
{
    nlohmann::json stagesJson = nlohmann::json::array();
    for (const auto& st : s.stages)
        stagesJson.push_back({{"stage", st.stage}, {"count", st.count}, {"total_ms", st.totalMs}, {"mean_ms", st.meanMs},
                              {"p50_ms", st.p50Ms}, {"p95_ms", st.p95Ms}, {"bytes", st.bytes}});
    const auto& m = s.mapReduce;
    return {{"input", a.input},
            {"output", a.output},
            {"width", a.width},
            {"height", a.height},
            {"mode", a.mode},
            {"step", a.step},
            {"brick", s.brickSize},
            {"value_range", {s.valueRange.first, s.valueRange.second}},
            {"bricks", {{"total", s.bricksTotal}, {"cast", s.bricksCast}, {"empty", s.bricksEmpty},
                        {"skipped_by_stats", s.bricksSkippedByStats}, {"occluded", s.bricksOccluded}, {"from_cache", s.bricksFromCache}, {"outside_view", s.bricksOutsideView},
                        {"read", s.bricksRead}, {"per_level", s.bricksPerLevel}}},
            {"io", {{"bytes_read", s.io.bytesRead}, {"bytes_decoded", s.io.bytesDecoded}, {"cache_hits", s.io.cacheHits},
                    {"cache_misses", s.io.cacheMisses}}},
            {"samples", s.samples},
            {"fragments", s.fragments},
            {"non_finite_voxels", s.nonFiniteVoxels},
            {"bytes_assembled", s.bytesAssembled},
            {"backend", s.backend},
            {"device", s.device},
            {"gpu", {{"bricks_resident", s.bricksResident}, {"bricks_uploaded", s.bricksUploaded}, {"bytes_uploaded", s.bytesUploaded}}},
            {"wall_ms", s.wallMs},
            {"mapreduce", {{"map_phase_ms", m.mapPhaseMs}, {"exchange_ms", m.exchangeMs}, {"sort_ms", m.sortMs},
                           {"reduce_ms", m.reduceMs}, {"values_emitted", m.valuesEmitted}, {"values_kept", m.valuesKept},
                           {"values_sent", m.valuesSent}, {"values_received", m.valuesReceived},
                           {"bytes_sent", m.bytesSent}, {"peak_slots", m.peakSlots}}},
            {"frames", frameMs.size()},
            {"frame_ms", frameMs},
            {"median_frame_ms", median(frameMs)},
            {"resident", resident},
            {"stages", stagesJson},
            {"transport", pipeline::describeTransport(&pipeline::processTransport())},
            {"partition", nameOf(partitionNames(), a.partition)},
            {"assign", nameOf(assignNames(), a.assign)},
            {"batch_bytes", a.batchBytes},
            {"ranks", ranksJson(s)}};
}

void printSummary(const RenderArgs& a, const stages::RenderStats& s)
{
    std::fprintf(stderr, "%s: %dx%d %s, %.1f ms\n", a.output.c_str(), a.width, a.height, a.mode.c_str(), s.wallMs);
    std::fprintf(stderr,
                 "bricks: %lld total, %lld read, %lld cast, %lld empty (%lld skipped unread), %lld occluded (unread), "
                 "%lld outside the view\n",
                 (long long)s.bricksTotal, (long long)s.bricksRead, (long long)s.bricksCast, (long long)s.bricksEmpty,
                 (long long)s.bricksSkippedByStats, (long long)s.bricksOccluded, (long long)s.bricksOutsideView);
    std::fprintf(stderr, "io: %.1f MB read from the file, %.1f MB decoded, chunk cache %llu hits / %llu misses\n",
                 double(s.io.bytesRead) * 1e-6, double(s.io.bytesDecoded) * 1e-6, (unsigned long long)s.io.cacheHits,
                 (unsigned long long)s.io.cacheMisses);
    if (s.backend == "cuda")
        std::fprintf(stderr, "backend: %s; bricks %lld resident on the GPU, %lld uploaded (%.1f MB)\n", s.device.c_str(),
                     (long long)s.bricksResident, (long long)s.bricksUploaded, double(s.bytesUploaded) * 1e-6);
    if (s.bricksPerLevel.size() > 1) {
        std::fprintf(stderr, "levels of detail:");
        for (std::size_t k = 0; k < s.bricksPerLevel.size(); ++k) std::fprintf(stderr, " L%zu=%lld", k, (long long)s.bricksPerLevel[k]);
        std::fprintf(stderr, "\n");
    }
    std::fprintf(stderr, "samples: %lld (%.1f M/s), fragments: %lld\n", (long long)s.samples,
                 s.wallMs > 0 ? double(s.samples) / s.wallMs * 1e-3 : 0.0, (long long)s.fragments);
    std::fprintf(stderr, "%-10s %8s %10s %10s %10s\n", "stage", "count", "total ms", "mean ms", "p95 ms");
    for (const auto& st : s.stages)
        std::fprintf(stderr, "%-10s %8llu %10.2f %10.3f %10.3f\n", st.stage.c_str(), (unsigned long long)st.count,
                     st.totalMs, st.meanMs, st.p95Ms);
}

/// Fails before any work if the output cannot be written: wrong extension, missing folder,
/// or the input itself.
void checkOutput(const std::string& output, const std::string& input)
{
    stages::imageFormatFor(output);
    const fs::path out(output);
    const fs::path dir = out.has_parent_path() ? out.parent_path() : fs::path(".");
    std::error_code ec;
    if (!fs::is_directory(dir, ec)) throw InputError(output + ": folder " + dir.string() + " does not exist");
    const std::string inputFile = input.substr(0, input.find(":/"));
    if (fs::exists(out, ec) && fs::equivalent(out, fs::path(inputFile), ec))
        throw InputError(output + ": refusing to overwrite the input");
}

int runRender(const RenderArgs& a)
{
    // MPI when started by a launcher (every rank renders its share), else the local queue.
    // Made first, so that errors below are reported once, by rank 0 (tools/voxstream.cpp).
    pipeline::Transport& transport = pipeline::processTransport(transportOptions(a));
    checkOutput(a.output, a.input);
    PreparedRender prepared = prepareRender(a, transport.rank(), "render");
    {
        // A sidecar or a detached NRRD header names other files: the output may be one of them.
        std::error_code ec;
        for (const std::string& f : prepared.volume->info().files)
            if (fs::exists(a.output, ec) && fs::equivalent(fs::path(a.output), fs::path(f), ec))
                throw InputError(a.output + ": refusing to overwrite " + f + ", which the input " + a.input + " reads");
    }
    prepared.options.progress = a.progress || storage::ProgressBar::stderrIsTerminal();
    const stages::RenderOptions& o = prepared.options;
    const bool resident = prepared.resident;
    const auto& bg = prepared.background;
    if (o.reference && transport.size() > 1) throw InputError("--reference renders on one rank (start it without a launcher)");
    std::optional<stages::Renderer> renderer;
    if (!o.reference) renderer.emplace(*prepared.volume, o, transport);
    stages::RenderResult result;
    std::vector<double> frameMs;
    for (int f = 0; f < a.frames; ++f) {
        result = o.reference ? stages::renderReference(*prepared.volume, o) : renderer->render(o.camera);
        frameMs.push_back(result.stats.wallMs);
    }
    if (transport.rank() == 0) {
        // Once per run, on rank 0 (stats are summed over ranks there), not once per brick.
        if (result.stats.nonFiniteVoxels > 0)
            std::fprintf(stderr, "voxstream render: note: %lld NaN/Inf voxels in the bricks read, rendered transparent\n",
                         (long long)result.stats.nonFiniteVoxels);
        stages::writeImage(a.output, result.image, {float(bg[0]), float(bg[1]), float(bg[2])});
        if (a.statsPath == "-") {
            std::cout << std::setw(2) << statsJson(a, result.stats, frameMs, resident) << "\n" << std::flush;
        } else if (!a.statsPath.empty()) {
            const std::string tmp = a.statsPath + ".tmp";
            std::ofstream f(tmp);
            f << std::setw(2) << statsJson(a, result.stats, frameMs, resident) << "\n";
            f.close();
            if (!f) throw Error(a.statsPath + ": cannot write");
            fs::rename(tmp, a.statsPath);
        }
        if (a.verbose) {
            printSummary(a, result.stats);
            if (a.frames > 1) std::fprintf(stderr, "frames: %d, median %.2f ms\n", a.frames, median(frameMs));
        }
    }
    return 0;
}

} // namespace

Runner addRender(CLI::App& app)
{
    auto args = std::make_shared<RenderArgs>();
    CLI::App* cmd = app.add_subcommand("render", "Ray cast a volume into an image (.png or .npy)");
    cmd->add_option("-o,--output", args->output, "image to write: .png (8-bit over --background) or .npy (float32 HxWx4, premultiplied)")
        ->required();
    addRenderOptions(cmd, args);
    cmd->add_option("--stats", args->statsPath, "write render statistics as JSON to FILE (-: to stdout)")->type_name("FILE");
    cmd->add_option("--frames", args->frames, "render the frame N times (timing; the last image is written)")
        ->check(CLI::Range(1, 100000))
        ->capture_default_str();
    cmd->add_flag("-v,--verbose", args->verbose, "print a per-stage summary on stderr");
    cmd->add_flag("--progress", args->progress, "progress bar for frames of over 256 MiB of voxels even when stderr is not a terminal");
    cmd->add_flag("--reference", args->reference, "ground truth: double precision, one brick, step / 8, exact TF, no early termination, LOD or skipping");
    return [args] { return runRender(*args); };
}

} // namespace vx::cli
