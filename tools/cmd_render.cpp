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
#include "stages/render.hpp"
#include "stages/transfer_function.hpp"
#include "storage/brick_store.hpp"
#include "storage/dtype.hpp"
#include "storage/store_reader.hpp"
#include "storage/volume.hpp"
#include "tools/cli.hpp"
#include "tools/cli_util.hpp"

namespace vx::cli {
namespace {

namespace fs = std::filesystem;

struct RenderArgs {
    std::string input, output;
    std::string dims, dtype, spacing, origin;
    int width = 512, height = 512;
    double azimuth = 0, elevation = 0, zoom = 1;
    bool ortho = false;
    std::string tf = "cool-warm", tfRange;
    double opacityUnit = 0;
    double step = 0.5;
    std::string mode = "dvr";
    double ert = 0.998;
    int brick = 64;
    std::string background = "0,0,0";
    int threads = 0;
    std::size_t slots = 0;
    std::string statsPath;
    bool verbose = false;
    int frames = 1;
    bool noEmptySkip = false;
    bool brickGiven = false;
    std::string lod = "auto";
    double lodPixels = 1;
    std::string memory = "1G";
    // ranks (MPI)
    std::string partition = "round-robin", assign = "kd", batch = "1M";
};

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
            {"brick", a.brick},
            {"value_range", {s.valueRange.first, s.valueRange.second}},
            {"bricks", {{"total", s.bricksTotal}, {"cast", s.bricksCast}, {"empty", s.bricksEmpty},
                        {"skipped_by_stats", s.bricksSkippedByStats}, {"occluded", s.bricksOccluded}, {"from_cache", s.bricksFromCache}, {"outside_view", s.bricksOutsideView},
                        {"read", s.bricksRead}, {"per_level", s.bricksPerLevel}}},
            {"io", {{"bytes_read", s.io.bytesRead}, {"bytes_decoded", s.io.bytesDecoded}, {"cache_hits", s.io.cacheHits},
                    {"cache_misses", s.io.cacheMisses}}},
            {"samples", s.samples},
            {"fragments", s.fragments},
            {"bytes_assembled", s.bytesAssembled},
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
            {"partition", a.partition},
            {"assign", a.assign},
            {"batch_bytes", parseBytes(a.batch, "--batch")},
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
    pipeline::Transport& transport = pipeline::processTransport();
    checkOutput(a.output, a.input);
    std::unique_ptr<tbb::global_control> threads;
    if (a.threads > 0)
        threads = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, std::size_t(a.threads));

    storage::OpenOptions open;
    if (!a.dims.empty()) open.dims = storage::parseIndex3(a.dims, "--dims");
    if (!a.dtype.empty()) open.dtype = storage::parseDType(a.dtype);

    stages::RenderOptions o;
    if (a.mode == "dvr") o.mode = stages::RenderMode::Dvr;
    else if (a.mode == "mip") o.mode = stages::RenderMode::Mip;
    else throw InputError("--mode must be dvr or mip, got '" + a.mode + "'");
    o.camera.width = a.width;
    o.camera.height = a.height;
    o.camera.azimuth = a.azimuth;
    o.camera.elevation = a.elevation;
    o.camera.zoom = a.zoom;
    o.camera.parallel = a.ortho;
    o.transferFunction = stages::loadTransferFunction(a.tf);
    if (!a.tfRange.empty()) {
        const auto r = parseDoubles<2>(a.tfRange, "--tf-range");
        o.tfRange = std::make_pair(r[0], r[1]);
    }
    if (a.opacityUnit != 0) o.opacityUnit = a.opacityUnit;
    o.step = a.step;
    o.ert = a.ert;
    o.brickSize = a.brick;
    o.slots = a.slots;
    o.skipEmpty = !a.noEmptySkip;
    if (!a.spacing.empty()) o.spacing = storage::parseVec3(a.spacing, "--spacing", true);
    if (!a.origin.empty()) o.origin = storage::parseVec3(a.origin, "--origin", false);
    const auto bg = storage::parseVec3(a.background, "--background", false);
    if (a.partition == "round-robin") o.partition = pipeline::KeyPartition::Kind::RoundRobin;
    else if (a.partition == "tiles") o.partition = pipeline::KeyPartition::Kind::Tiles;
    else throw InputError("--partition must be round-robin or tiles, got '" + a.partition + "'");
    if (a.assign == "kd") o.assign = stages::RenderOptions::BrickAssign::Kd;
    else if (a.assign == "round-robin") o.assign = stages::RenderOptions::BrickAssign::RoundRobin;
    else throw InputError("--assign must be kd or round-robin, got '" + a.assign + "'");
    o.batchBytes = std::size_t(parseBytes(a.batch, "--batch"));

    if (a.frames < 1 || a.frames > 100000) throw InputError("--frames must be in [1, 100000]");
    const std::uint64_t memory = parseBytes(a.memory, "--memory");
    // A brick store is named by its file alone (or file:/levels/K, an ordinary dataset).
    std::unique_ptr<storage::OpenedStore> store;
    std::unique_ptr<storage::VolumeSource> volume;
    if (a.input.find(":/") == std::string::npos && storage::isBrickStore(a.input)) {
        store = storage::openStore(a.input);
        volume = std::move(store->levels[0]);
        if (!a.brickGiven) o.brickSize = store->chunk; // bricks = chunks: statistics apply
        o.store = store.get();
    } else {
        volume = storage::openVolume(a.input, open);
    }
    if (transport.rank() == 0 && volume->info().readPath.find("slower") != std::string::npos)
        std::fprintf(stderr, "voxstream render: note: %s: read through %s\n", a.input.c_str(), volume->info().readPath.c_str());
    o.lod = a.lod == "auto" ? -1 : int(parseDoubles<1>(a.lod, "--lod")[0]);
    if (a.lod != "auto" && (o.lod < 0 || std::to_string(o.lod) != a.lod))
        throw InputError("--lod must be auto or a level number, got '" + a.lod + "'");
    o.lodPixels = a.lodPixels;
    // Hold the volume in memory (as assembled bricks) when it fits half the budget: later
    // frames then read no file.
    // Otherwise bricks stream through a chunk cache of a quarter of it.
    const bool resident = std::uint64_t(volume->info().voxelCount()) * sizeof(float) <= memory / 2;
    if (resident) {
        o.brickCacheBytes = std::size_t(memory / 2); // bricks assembled once, kept for every frame
    } else {
        // A quarter of the budget, but room for the chunks that bricks in flight share
        // (a brick's apron reaches into 7 neighbouring chunks).
        volume->setCacheCapacity(std::size_t(std::max<std::uint64_t>(memory / 4, 64ull << 20)));
        if (store)
            for (std::size_t k = 1; k < store->levels.size(); ++k) store->levels[k]->setCacheCapacity(std::size_t(memory / 16));
    }
    stages::Renderer renderer(*volume, o, transport);
    stages::RenderResult result;
    std::vector<double> frameMs;
    for (int f = 0; f < a.frames; ++f) {
        result = renderer.render(o.camera);
        frameMs.push_back(result.stats.wallMs);
    }
    if (transport.rank() == 0) {
        stages::writeImage(a.output, result.image, {float(bg[0]), float(bg[1]), float(bg[2])});
        if (!a.statsPath.empty()) {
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
    cmd->add_option("input", args->input, "file.h5:/dataset, a raw file (with its .json sidecar or --dims/--dtype), or a sidecar .json")
        ->required();
    cmd->add_option("-o,--output", args->output, "image to write: .png (8-bit over --background) or .npy (float32 HxWx4, premultiplied)")
        ->required();
    cmd->add_option("--dims", args->dims, "raw input: X,Y,Z voxels");
    cmd->add_option("--dtype", args->dtype, "raw input: u8, i8, u16, i16, u32, i32, f32, f64");
    cmd->add_option("--spacing", args->spacing, "X,Y,Z voxel spacing (overrides the file's)");
    cmd->add_option("--origin", args->origin, "X,Y,Z world position of voxel (0,0,0) (overrides the file's)");
    cmd->add_option("--width", args->width, "image width in pixels")->capture_default_str();
    cmd->add_option("--height", args->height, "image height in pixels")->capture_default_str();
    cmd->add_option("--azimuth", args->azimuth, "degrees about the view-up, as ParaView's camera")->capture_default_str();
    cmd->add_option("--elevation", args->elevation, "degrees about the camera's right axis, as ParaView's camera")->capture_default_str();
    cmd->add_option("--zoom", args->zoom, "zoom factor (> 1 magnifies)")->capture_default_str();
    cmd->add_flag("--ortho", args->ortho, "parallel projection (parallel scale = bounding-sphere radius)");
    cmd->add_option("--tf", args->tf, "transfer function: grayscale, viridis, cool-warm, ... or a ParaView preset .json")->capture_default_str();
    cmd->add_option("--tf-range", args->tfRange, "LO,HI data values the transfer function spans (default: the data's range)");
    cmd->add_option("--opacity-unit", args->opacityUnit, "distance over which the TF opacity applies (default: smallest spacing)");
    cmd->add_option("--step", args->step, "sample step in units of the smallest spacing")->capture_default_str();
    cmd->add_option("--mode", args->mode, "dvr (emission-absorption) or mip (maximum intensity)")->capture_default_str();
    cmd->add_option("--ert", args->ert, "early ray termination opacity; 1 disables it")->capture_default_str();
    cmd->add_option_function<int>(
           "--brick", [args](int v) { args->brick = v, args->brickGiven = true; },
           "voxels per brick edge (default 64; a brick store's chunk size)");
    cmd->add_option("--lod", args->lod, "level of detail of a brick store: auto (per brick) or a level number (0 = full)")
        ->capture_default_str();
    cmd->add_option("--lod-pixels", args->lodPixels, "auto LOD: the coarsest level whose voxels cover at most this many pixels")
        ->capture_default_str();
    cmd->add_option("--background", args->background, "R,G,B in [0,1] under the PNG")->capture_default_str();
    cmd->add_option("--threads", args->threads, "worker threads (default: all cores)");
    cmd->add_option("--slots", args->slots, "bricks in flight (default: 2 per thread + 2)");
    cmd->add_option("--stats", args->statsPath, "write render statistics as JSON");
    cmd->add_option("--frames", args->frames, "render the frame N times (timing; the last image is written)")->capture_default_str();
    cmd->add_option("--memory", args->memory, "memory budget; the volume is held in memory when it fits half of it")->capture_default_str();
    cmd->add_option("--partition", args->partition, "pixels among ranks: round-robin (pixel % ranks) or tiles (64^2 tiles dealt round-robin)")
        ->capture_default_str();
    cmd->add_option("--assign", args->assign, "bricks among ranks: kd (k-d split of the brick grid) or round-robin")
        ->capture_default_str();
    cmd->add_option("--batch", args->batch, "fragment batch size sent to another rank (bytes, K/M/G)")->capture_default_str();
    cmd->add_flag("--no-empty-skip", args->noEmptySkip, "cast every brick and sample, even where the TF is transparent (same image, slower)");
    cmd->add_flag("-v,--verbose", args->verbose, "print a per-stage summary on stderr");
    return [args] { return runRender(*args); };
}

} // namespace vx::cli
