// voxstream render INPUT -o IMAGE [options]
#include <cstdio>
#include <iostream>
#include <algorithm>
#include <vector>
#include <memory>
#include <optional>

#include <nlohmann/json.hpp>
#include <tbb/global_control.h>

#include "pipeline/atomic_file.hpp"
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

double median(std::vector<double> v)
{
    if (v.empty()) return 0;
    std::sort(v.begin(), v.end());
    const std::size_t n = v.size();
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/// The frame's figures (stages::statsJson) and what this command rendered.
nlohmann::json statsJson(const RenderArgs& a, const stages::RenderOptions& o, const stages::RenderStats& s, const std::vector<double>& frameMs,
                         bool resident, const storage::VolumeInfo& info)
{
    nlohmann::json j = stages::statsJson(s);
    // The camera and opacity unit the frame used, as ParaView names them (so that a ParaView
    // script can set up the same view).
    const stages::VolumeGeometry geometry = stages::volumeGeometry(info, o);
    const stages::Camera camera(geometry.bounds(), o.camera);
    const auto xyz = [](const hd::Vec3d& v) { return nlohmann::json::array({v.x, v.y, v.z}); };
    j["camera"] = {{"position", xyz(camera.position())},     {"focal_point", xyz(camera.focalPoint())},
                   {"view_up", xyz(camera.viewUp())},        {"view_angle", camera.viewAngle()},
                   {"parallel_scale", camera.parallelScale()}, {"parallel", camera.parallel()}};
    j["opacity_unit"] = o.opacityUnit.value_or(geometry.defaultOpacityUnit());
    j["input"] = a.input;
    j["output"] = a.output;
    j["width"] = a.width;
    j["height"] = a.height;
    j["mode"] = a.mode;
    j["step"] = o.step;
    j["threads"] = stages::workerThreads();
    j["frames"] = frameMs.size();
    j["frame_ms"] = frameMs;
    j["median_frame_ms"] = median(frameMs);
    j["resident"] = resident;
    j["transport"] = pipeline::describeTransport(&pipeline::processTransport());
    j["partition"] = nameOf(partitionNames(), a.partition);
    j["assign"] = nameOf(assignNames(), a.assign);
    j["batch_bytes"] = a.batchBytes;
    return j;
}

void printSummary(const RenderArgs& a, const stages::RenderStats& s)
{
    std::fprintf(stderr, "%s: %dx%d %s, %.1f ms\n%s", a.output.c_str(), a.width, a.height, a.mode.c_str(), s.wallMs,
                 stages::statsSummary(s).c_str());
}

int runRender(const RenderArgs& a)
{
    // MPI when started by a launcher (every rank renders its share), else the local queue.
    // Made first, so that errors below are reported once, by rank 0 (tools/voxstream.cpp).
    pipeline::Transport& transport = pipeline::processTransport(transportOptions(a));
    stages::imageFormatFor(a.output);
    PreparedRender prepared = prepareRender(a, transport.rank(), "render"); // checks a.outputs against the inputs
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
            note("render", std::to_string(result.stats.nonFiniteVoxels) + " NaN/Inf voxels in the bricks read, rendered transparent" +
                               (prepared.volume->info().dtype == storage::DType::F64 ? " (f64 beyond float32's range reads as +-Inf)" : ""));
        // Both outputs written, then both moved into place: neither appears if either fails.
        pipeline::AtomicFile image(a.output);
        stages::writeImage(image, result.image, bg);
        std::optional<pipeline::AtomicFile> stats;
        if (a.statsPath == "-") {
            std::cout << statsJson(a, o, result.stats, frameMs, resident, prepared.volume->info()).dump(2) << "\n" << std::flush;
        } else if (!a.statsPath.empty()) {
            stats.emplace(a.statsPath);
            stats->write(statsJson(a, o, result.stats, frameMs, resident, prepared.volume->info()).dump(2) + "\n");
        }
        pipeline::commitAll({&image, stats ? &*stats : nullptr});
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
    cmd->add_option("-o,--output", args->output, "image to write: .png (8-bit over --background, RGBA with --background none) or .npy (float32 HxWx4, premultiplied)")
        ->required();
    addRenderOptions(cmd, args);
    cmd->add_option("--stats", args->statsPath, "write render statistics as JSON to FILE (-: to stdout)")->type_name("FILE");
    cmd->add_option("--frames", args->frames, "render the frame N times (timing; the last image is written)")
        ->check(CLI::Range(1, 100000))
        ->capture_default_str();
    cmd->add_flag("-v,--verbose", args->verbose, "print a per-stage summary on stderr");
    cmd->add_flag("--progress", args->progress, "progress bars (on a terminal without asking): frames of over 256 MiB of voxels, long --reference renders and "
                  "--max-error's reference");
    cmd->add_flag("--reference", args->reference, "ground truth: double precision, one brick, step / 8, exact TF, no early termination, LOD or skipping");
    return [args] {
        args->outputs = {args->output};
        if (args->statsPath != "-") args->outputs.push_back(args->statsPath); // (-: stdout)
        return runRender(*args);
    };
}

} // namespace vx::cli
