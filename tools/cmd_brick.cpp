// `voxstream brick INPUT -o STORE.h5`: convert a volume into the brick store (re-chunked,
// zstd, level-of-detail pyramid, per-chunk statistics), never holding it in memory.

#include <cstdint>
#include <iomanip>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>

#include "pipeline/error.hpp"
#include "storage/brick_store.hpp"
#include "storage/dtype.hpp"
#include "storage/progress.hpp"
#include "storage/volume.hpp"
#include "tools/cli.hpp"
#include "tools/cli_util.hpp"

namespace vx::cli {

namespace {

using namespace vx::storage;

struct BrickArgs {
    std::string input;
    std::string output;
    std::string dims;
    std::string dtype;
    int chunk = 64;
    std::string levels = "auto";
    int zstd = 3;
    bool shuffle = false;
    std::string memory = "1G";
    bool progress = false;
    bool verbose = false;
    bool allowExternalFiles = false;
};

int parseLevels(const std::string& text)
{
    if (text == "auto") {
        return -1;
    }
    std::size_t used = 0;
    int n = 0;
    try {
        n = std::stoi(text, &used);
    } catch (const std::exception&) {
        used = 0;
    }
    if (used != text.size() || text.empty()) {
        throw InputError("--levels: '" + text + "' is neither a number nor auto");
    }
    if (n < 1) {
        throw InputError("--levels " + text + " must be >= 1 (or auto)");
    }
    return n;
}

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
    options.levels = parseLevels(a.levels);
    options.zstdLevel = a.zstd;
    options.shuffle = a.shuffle;
    options.memoryBytes = parseBytes(a.memory, "--memory");
    options.progress = a.progress || ProgressBar::stderrIsTerminal();

    OpenOptions open;
    open.allowExternalFiles = a.allowExternalFiles;
    if (!a.dims.empty()) {
        open.dims = parseIndex3(a.dims, "--dims");
    }
    if (!a.dtype.empty()) {
        try {
            open.dtype = parseDType(a.dtype);
        } catch (const InputError& e) {
            throw InputError(std::string("--dtype: ") + e.what());
        }
    }
    std::unique_ptr<VolumeSource> source = openVolume(a.input, open);
    // The input's chunk cache is part of the budget (writeBrickStore counts it).
    source->setCacheCapacity(static_cast<std::size_t>(brickInputCacheBytes(source->info(), options)));

    const BrickStoreReport report = writeBrickStore(*source, a.output, options);

    if (a.verbose) {
        const VolumeInfo& info = source->info();
        const double inputBytes = static_cast<double>(info.voxelCount()) * static_cast<double>(dtypeSize(info.dtype));
        const double ratio = report.bytesOut > 0 ? static_cast<double>(report.bytesIn) / report.bytesOut : 0.0;
        std::cout << "brick: wrote " << a.output << " (" << dimsText(info.dims) << " " << dtypeName(info.dtype) << ", "
                  << report.levels << " levels, " << report.chunks << " chunks of " << options.chunk << "^3, zstd "
                  << options.zstdLevel << (options.shuffle ? " + shuffle" : "") << ")\n";
        std::cout << "brick: " << megabytes(static_cast<double>(report.bytesIn)) << " -> "
                  << megabytes(static_cast<double>(report.bytesOut)) << " (ratio " << std::fixed << std::setprecision(2)
                  << ratio << ") in " << std::setprecision(2) << report.seconds << " s, input " << std::setprecision(1)
                  << (report.seconds > 0 ? inputBytes / 1e6 / report.seconds : 0.0) << " MB/s\n";
    }
    return 0;
}

} // namespace

Runner addBrick(CLI::App& app)
{
    auto a = std::make_shared<BrickArgs>();
    CLI::App* cmd = app.add_subcommand(
        "brick", "Convert a volume into the brick store: chunked, zstd, level-of-detail pyramid, per-chunk stats");
    cmd->add_option("input", a->input, "file.h5:/dataset, a raw file (with its .json sidecar or --dims/--dtype), ...")
        ->required();
    cmd->add_option("-o,--output", a->output, "the store to write: STORE.h5 (and STORE.xdmf beside it)")->required();
    cmd->add_option("--dims", a->dims, "raw input without sidecar: X,Y,Z voxels");
    cmd->add_option("--dtype", a->dtype, "raw input without sidecar: u8, i8, u16, i16, u32, i32, f32 or f64");
    cmd->add_option("--chunk", a->chunk, "chunk edge in voxels, even, 8..1024")->capture_default_str();
    cmd->add_option("--levels", a->levels, "levels in all (1 = full resolution only), or auto: down to one chunk")
        ->capture_default_str();
    cmd->add_option("--zstd", a->zstd, "zstd level, 1..22")->capture_default_str();
    cmd->add_flag("--shuffle", a->shuffle, "byte-shuffle before zstd (often smaller for u16/f32)");
    cmd->add_option("--memory", a->memory, "working memory to stay within (e.g. 512M, 4G)")->capture_default_str();
    cmd->add_flag("--progress", a->progress, "progress bar on stderr even when it is not a terminal");
    cmd->add_flag("-v,--verbose", a->verbose, "print what was written, the compression ratio and input MB/s");
    cmd->add_flag("--allow-external-files", a->allowExternalFiles,
                  "read files the input refers to (a sidecar's file, an NRRD data file, HDF5 external storage) outside its folder");
    return [a] { return runBrick(*a); };
}

} // namespace vx::cli
