#include <unistd.h>

// `voxstream make KIND -o OUT --dims X,Y,Z`: write a synthetic volume slab by slab.
#include <algorithm>
#include <chrono>
#include <cstdint>
#include <iostream>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include <tbb/blocked_range.h>
#include <tbb/parallel_reduce.h>

#include "pipeline/error.hpp"
#include "storage/dtype.hpp"
#include "storage/progress.hpp"
#include "storage/synthetic.hpp"
#include "storage/volume.hpp"
#include "storage/brick_store.hpp"
#include "storage/volume_detail.hpp"
#include "tools/cli.hpp"
#include "tools/cli_values.hpp"

namespace vx::cli {

namespace {

using namespace vx::storage;

/// About this many bytes of float32 per generated slab: memory stays flat as dims grow
/// (one z-slice is the floor, for slices larger than this).
constexpr std::int64_t kSlabBytes = 32ll << 20;
/// writeSlab takes whole z-slices, so one slice of floats is the smallest buffer: 1 GiB.
constexpr std::int64_t kMaxSliceVoxels = std::int64_t(1) << 28;

struct MakeOptions {
    std::string kind;
    std::string output;
    Index3 dims{0, 0, 0};
    DType dtype = DType::F32;
    Vec3d spacing{1, 1, 1};
    Vec3d origin{0, 0, 0};
    std::uint64_t seed = 1;
    bool verbose = false;
    bool store = false;
    bool overwrite = false;
    int chunk = 64;
    int zstd = 3;
    std::uint64_t memoryBytes = std::uint64_t(1) << 30;
};

/// main() may hand us the root app (we add "make") or the "make" subcommand itself.
CLI::App* subcommandOf(CLI::App& app, const char* name, const char* description)
{
    return app.get_name() == name ? &app : app.add_subcommand(name, description);
}

struct Range {
    float lo = std::numeric_limits<float>::infinity();
    float hi = -std::numeric_limits<float>::infinity();
};

/// Scales values by `scale` in place and returns their min/max, in parallel.
Range scaleAndMeasure(std::span<float> values, float scale)
{
    return tbb::parallel_reduce(
        tbb::blocked_range<std::size_t>(0, values.size(), 1u << 16), Range{},
        [&](const tbb::blocked_range<std::size_t>& r, Range m) {
            for (std::size_t i = r.begin(); i != r.end(); ++i) {
                const float v = values[i] * scale;
                values[i] = v;
                m.lo = std::min(m.lo, v);
                m.hi = std::max(m.hi, v);
            }
            return m;
        },
        [](Range a, const Range& b) {
            return Range{std::min(a.lo, b.lo), std::max(a.hi, b.hi)};
        });
}

int runMake(const MakeOptions& o)
{
    const auto start = std::chrono::steady_clock::now();
    const SyntheticKind kind = parseSyntheticKind(o.kind);
    const Index3 dims = o.dims;
    const DType dtype = o.dtype;
    checkedVoxelCount(dims, dtype, o.output);
    if (o.store) {
        // Straight into a brick store: voxels are computed as the writer asks for them,
        // so no intermediate file and no memory that grows with dims.
        if (o.output.find(":/") != std::string::npos)
            throw InputError(o.output + ": --store writes a whole file (STORE.h5), not a dataset");
        const auto source = syntheticVolume(kind, dims, o.seed, dtype, o.spacing, o.origin);
        BrickStoreOptions options;
        options.chunk = o.chunk;
        options.zstdLevel = o.zstd;
        options.memoryBytes = o.memoryBytes;
        options.progress = ProgressBar::stderrIsTerminal();
        const BrickStoreReport report = writeBrickStore(*source, o.output, options);
        if (o.verbose)
            std::cout << "make: wrote store " << o.output << " (" << syntheticKindName(kind) << ", " << dimsText(dims) << " "
                      << dtypeName(dtype) << ", " << report.levels << " levels) in " << report.seconds << " s\n";
        return 0;
    }
    if (dims[0] * dims[1] > kMaxSliceVoxels) {
        throw InputError("--dims: a z-slice of " + std::to_string(dims[0]) + "x" + std::to_string(dims[1]) +
                         " voxels is too large (at most 2^28 voxels per slice)");
    }

    VolumeInfo info;
    info.dims = dims;
    info.dtype = dtype;
    info.spacing = o.spacing;
    info.origin = o.origin;
    info.name = o.output;
    std::unique_ptr<VolumeWriter> writer =
        createVolume(o.output, info, o.overwrite ? ExistingFile::Replace : ExistingFile::Refuse);

    // Synthetic values lie in [0, 1]; integers get the type's full range.
    const float scale = static_cast<float>(dtypeMax(dtype));
    const std::int64_t slice = dims[0] * dims[1];
    const std::int64_t slabZ =
        std::clamp<std::int64_t>(kSlabBytes / (slice * static_cast<std::int64_t>(sizeof(float))), 1, dims[2]);
    std::vector<float> slab(static_cast<std::size_t>(slabZ * slice));
    Range range;
    ProgressBar progress("make", std::uint64_t(dims[2]) * std::uint64_t(slice) * dtypeSize(dtype), ProgressBar::stderrIsTerminal());
    for (std::int64_t z0 = 0; z0 < dims[2]; z0 += slabZ) {
        const std::int64_t nz = std::min(slabZ, dims[2] - z0);
        const std::span<float> part(slab.data(), static_cast<std::size_t>(nz * slice));
        generateSlab(kind, dims, o.seed, z0, nz, part);
        const Range r = scaleAndMeasure(part, scale);
        range.lo = std::min(range.lo, r.lo);
        range.hi = std::max(range.hi, r.hi);
        writer->writeSlab(z0, nz, part);
        progress.add(std::uint64_t(nz) * std::uint64_t(slice) * dtypeSize(dtype));
    }
    progress.finish();
    // Quantization is monotone, so the stored min/max are the quantized float min/max.
    writer->setValueRange({quantize(dtype, range.lo), quantize(dtype, range.hi)});
    writer->commit();

    if (o.verbose) {
        const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        std::cout << "make: wrote " << o.output << " (" << syntheticKindName(kind) << ", " << dimsText(dims) << " "
                  << dtypeName(dtype) << ") in " << seconds << " s\n";
    }
    return 0;
}

} // namespace

Runner addMake(CLI::App& app)
{
    auto o = std::make_shared<MakeOptions>();
    CLI::App* sub = subcommandOf(app, "make", "Write a synthetic volume (HDF5 or raw + JSON sidecar)");
    sub->add_option("kind", o->kind, "marschner-lobb, sphere, box, shells, supernova or plume")->required();
    sub->add_option("-o,--output", o->output, "file.h5:/dataset, or a raw file (sidecar <file>.json)")->required();
    using detail::kMaxCoordinate;
    using detail::kMinSpacing;
    addParsed(sub, "--dims", o->dims, parseIndex3, "volume size X,Y,Z in voxels")->type_name("X,Y,Z")->required();
    addChoice(sub, "--dtype", o->dtype, Names<DType>{{"u8", DType::U8}, {"u16", DType::U16}, {"f32", DType::F32}},
              "voxel type (integers use their full range)", canonicalDType);
    sub->add_option("--seed", o->seed, "noise seed (supernova, plume)")->capture_default_str();
    addParsed(sub, "--spacing", o->spacing, [](std::string_view t) { return parseVec3(t, kMinSpacing, kMaxCoordinate); },
              "voxel spacing X,Y,Z")
        ->type_name("X,Y,Z")
        ->default_str("1,1,1");
    addParsed(sub, "--origin", o->origin, [](std::string_view t) { return parseVec3(t, -kMaxCoordinate, kMaxCoordinate); },
              "world position of voxel (0,0,0) as X,Y,Z")
        ->type_name("X,Y,Z")
        ->default_str("0,0,0");
    sub->add_flag("-v,--verbose", o->verbose, "print what was written and how long it took");
    sub->add_flag("--overwrite", o->overwrite,
                  "file.h5:/name: replace the whole existing file, whatever else it holds (without it, a file holding other objects is refused)");
    sub->add_flag("--store", o->store, "write a brick store (OUT is STORE.h5), computing voxels as they are written");
    sub->add_option("--chunk", o->chunk, "--store: chunk edge")->capture_default_str();
    sub->add_option("--zstd", o->zstd, "--store: zstd level")->capture_default_str();
    addParsed(sub, "--memory", o->memoryBytes, parseBytes, "--store: working memory to stay within")
        ->type_name("SIZE")
        ->default_str("1G");
    return [o] { return runMake(*o); };
}

} // namespace vx::cli
