// `voxstream brick INPUT -o STORE.h5`: convert a volume into the brick store (re-chunked,
// zstd, level-of-detail pyramid, per-chunk statistics), never holding it in memory.

#include <cstdint>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <memory>
#include <optional>
#include <sstream>
#include <string>

#include "pipeline/error.hpp"
#include "storage/brick_store.hpp"
#include "storage/dtype.hpp"
#include "storage/progress.hpp"
#include "storage/volume.hpp"
#include "tools/cli.hpp"
#include "tools/cli_values.hpp"

namespace vx::cli {

namespace {

using namespace vx::storage;

struct BrickArgs {
    std::string input;
    std::string output;
    std::optional<Index3> dims;
    std::optional<DType> dtype;
    int chunk = 64;
    int levels = -1; ///< -1: auto
    int zstd = 3;
    bool shuffle = false;
    std::uint64_t memoryBytes = std::uint64_t(1) << 30;
    bool progress = false;
    bool verbose = false;
    bool allowExternalFiles = false;
    std::optional<Vec3d> spacing, origin;
    std::optional<std::int64_t> timeStep;
};

std::string megabytes(double bytes)
{
    std::ostringstream s;
    s << std::fixed << std::setprecision(1) << bytes / 1e6 << " MB";
    return s.str();
}


int runBrick(const BrickArgs& a)
{
    BrickStoreOptions options;
    options.chunk = a.chunk;
    options.levels = a.levels;
    options.zstdLevel = a.zstd;
    options.shuffle = a.shuffle;
    options.memoryBytes = a.memoryBytes;
    options.progress = a.progress || ProgressBar::stderrIsTerminal();

    OpenOptions open;
    open.allowExternalFiles = a.allowExternalFiles;
    open.dims = a.dims;
    open.dtype = a.dtype;
    open.timeStep = a.timeStep;
    options.spacing = a.spacing;
    options.origin = a.origin;
    std::unique_ptr<VolumeSource> source = openVolume(a.input, open);
    // The input's chunk cache is part of the budget (writeBrickStore counts it).
    source->setCacheCapacity(static_cast<std::size_t>(brickInputCacheBytes(source->info(), options)));

    const BrickStoreReport report = writeBrickStore(*source, a.output, options);

    if (a.verbose) {
        // Figures of what happened: bytes the input's reader took from its files, the store's
        // size on disk, and the chunks (all levels) before and after zstd.
        const VolumeInfo& info = source->info();
        const VolumeSource::IoCounters io = source->ioCounters();
        std::error_code ec;
        const std::uintmax_t storeBytes = std::filesystem::file_size(a.output, ec);
        const double ratio = report.bytesOut > 0 ? static_cast<double>(report.bytesIn) / report.bytesOut : 0.0;
        std::cout << "brick: wrote " << a.output << " (" << dimsText(info.dims) << " " << dtypeName(info.dtype) << ", "
                  << report.levels << " levels, " << report.chunks << " chunks of " << options.chunk << "^3, zstd "
                  << options.zstdLevel << (options.shuffle ? " + shuffle" : "") << ")\n";
        std::cout << "brick: read " << megabytes(static_cast<double>(io.bytesRead)) << " from the input ("
                  << megabytes(static_cast<double>(io.bytesDecoded)) << " decoded), wrote "
                  << megabytes(ec ? 0.0 : static_cast<double>(storeBytes)) << " (chunks of all levels: "
                  << megabytes(static_cast<double>(report.bytesIn)) << " -> " << megabytes(static_cast<double>(report.bytesOut))
                  << ", ratio " << std::fixed << std::setprecision(2) << ratio << ") in " << std::setprecision(2)
                  << report.seconds << " s, " << std::setprecision(1)
                  << (report.seconds > 0 ? static_cast<double>(io.bytesRead) / 1e6 / report.seconds : 0.0)
                  << " MB/s read\n";
    }
    return 0;
}

} // namespace

Runner addBrick(CLI::App& app)
{
    auto a = std::make_shared<BrickArgs>();
    CLI::App* cmd = app.add_subcommand(
        "brick", "Convert a volume into the brick store: chunked, zstd, level-of-detail pyramid, per-chunk stats");
    cmd->add_option("input", a->input,
                    "file.h5:/dataset (or file.h5:dataset; 4-D with --time), a brick store, NRRD, .npy, a raw file (with its "
                    ".json sidecar or --dims/--dtype); f64 is read as float32, values beyond its range as +-Inf")
        ->required();
    cmd->add_option("-o,--output", a->output, "the store to write: STORE.h5, with STORE.xdmf (level 0, for ParaView and VisIt) and STORE.lodK.xdmf (level K) beside it")->required();
    addParsed(cmd, "--dims", a->dims, parseIndex3, "raw input without sidecar: X,Y,Z voxels")->type_name("X,Y,Z");
    addChoice(cmd, "--dtype", a->dtype, dtypeNames(), "raw input without sidecar: the voxel type", canonicalDType);
    addGeometryOptions(cmd, a->spacing, a->origin);
    addTimeOption(cmd, a->timeStep);
    cmd->add_option("--chunk", a->chunk, "chunk edge in voxels, even, 8..1024")->capture_default_str();
    addParsed(cmd, "--levels", a->levels, [](std::string_view t) { return parseAutoOrInt(t, 1, 64); },
              "levels in all, 1..64 (1 = full resolution only), or auto: down to one chunk")
        ->type_name("auto|N")
        ->default_str("auto");
    cmd->add_option("--zstd", a->zstd, "zstd level, 1..22")->capture_default_str();
    cmd->add_flag("--shuffle", a->shuffle, "byte-shuffle before zstd (often smaller for u16/f32)");
    addParsed(cmd, "--memory", a->memoryBytes, parseBytes, "working memory to stay within (e.g. 512M, 4G)")
        ->type_name("SIZE")
        ->default_str("1G");
    cmd->add_flag("--progress", a->progress, "progress bar on stderr even when it is not a terminal");
    cmd->add_flag("-v,--verbose", a->verbose, "print what was read from the input, the store's size, the chunks' compression ratio and MB/s read");
    cmd->add_flag("--allow-external-files", a->allowExternalFiles,
                  "read files the input refers to (a sidecar's file, an NRRD data file, HDF5 external storage) outside its folder");
    return [a] { return runBrick(*a); };
}

} // namespace vx::cli
