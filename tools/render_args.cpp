// The render options shared by `voxstream render` and `voxstream profile`.
#include "tools/render_args.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <string>
#include <variant>

#include "pipeline/atomic_file.hpp"
#include "pipeline/error.hpp"
#include "stages/max_error.hpp"
#include "stages/transfer_function.hpp"
#include "storage/brick_store.hpp"
#include "storage/dtype.hpp"
#include "storage/volume_spec.hpp"
#include "tools/cli_util.hpp"

namespace vx::cli {
namespace {

/// Chunk bytes that must stay cached for every chunk to be decoded once per frame. Bricks go
/// front to back, and a brick's high-side apron reaches into the next chunk along each axis;
/// the brick that owns that chunk comes about one slab of bricks earlier or later. So: two
/// slabs of chunks across the largest face of the chunk grid, plus the loads in flight.
std::uint64_t chunkReuseBytes(const storage::VolumeInfo& info)
{
    if (!info.chunk) return 0;
    const storage::Index3& c = *info.chunk;
    std::uint64_t g[3];
    for (std::size_t a = 0; a < 3; ++a) g[a] = std::uint64_t((info.dims[a] + c[a] - 1) / std::max<std::int64_t>(c[a], 1));
    const std::uint64_t face = std::max({g[0] * g[1], g[1] * g[2], g[0] * g[2]});
    const std::uint64_t chunkBytes = std::uint64_t(c[0] * c[1] * c[2]) * storage::dtypeSize(info.dtype);
    return chunkBytes * (2 * face + 256);
}

} // namespace

void addRenderOptions(CLI::App* cmd, const std::shared_ptr<RenderArgs>& args)
{
    cmd->add_option("input", args->input, "file.h5:/dataset, a raw file (with its .json sidecar or --dims/--dtype), or a sidecar .json")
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
    cmd->add_option("--dolly", args->dolly, "move the camera toward the focal point (distance / dolly; large values put it inside the volume)")
        ->capture_default_str();
    cmd->add_flag("--ortho", args->ortho, "parallel projection (parallel scale = bounding-sphere radius)");
    cmd->add_option("--tf", args->tf, "transfer function: grayscale, viridis, cool-warm, ... or a ParaView preset .json")->capture_default_str();
    cmd->add_option("--tf-range", args->tfRange, "LO,HI data values the transfer function spans (default: the data's range)");
    cmd->add_option("--opacity-unit", args->opacityUnit, "distance over which the TF opacity applies (default: smallest spacing)");
    cmd->add_option("--step", args->step, "sample step in units of the smallest spacing")->capture_default_str();
    std::string modes;
    for (const stages::Technique& t : stages::allTechniques())
        modes += (modes.empty() ? "" : ", ") + std::string(stages::techniqueName(t)) + " (" +
                 std::visit([](const auto& tech) { return std::string(std::decay_t<decltype(tech)>::kSummary); }, t) + ")";
    cmd->add_option("--mode", args->mode, "technique: " + modes)->capture_default_str();
    cmd->add_flag("--shade", args->shade, "light samples by their gradient (Blinn-Phong under a headlight, as ParaView's Shade); --mode dvr");
    cmd->add_option("--ambient", args->ambient, "shading: ambient coefficient (default 0.1, as vtkVolumeProperty)");
    cmd->add_option("--diffuse", args->diffuse, "shading: diffuse coefficient (default 0.7)");
    cmd->add_option("--specular", args->specular, "shading: specular coefficient (default 0.2)");
    cmd->add_option("--specular-power", args->specularPower, "shading: specular power (default 10)");
    cmd->add_option("--iso", args->iso, "--mode iso: V[,V2,...] the isosurface values (up to 8), in data units");
    cmd->add_option("--ert", args->ert, "early ray termination opacity; 1 disables it")->capture_default_str();
    cmd->add_option("--ert-scope", args->ertScope,
                    "fragment: each brick's fragment terminates on its own opacity (the image is the same for any schedule); "
                    "ray (CPU DVR): also counting the bricks in front already cast, fewer samples, the image varies within 1 - ert")
        ->capture_default_str();
    cmd->add_option_function<int>(
           "--brick", [args](int v) { args->brick = v, args->brickGiven = true; },
           "voxels per brick edge (default: 64 on the CPU, 128 on CUDA; for a brick store its chunk, on CUDA the chunk's multiple nearest 128)");
    cmd->add_option("--lod", args->lod, "level of detail of a brick store: auto (per brick) or a level number (0 = full)")
        ->capture_default_str();
    cmd->add_option("--lod-pixels", args->lodPixels, "auto LOD: the coarsest level whose voxels cover at most this many pixels")
        ->capture_default_str();
    cmd->add_option("--background", args->background, "R,G,B in [0,1] under the PNG")->capture_default_str();
    cmd->add_option("--threads", args->threads, "worker threads (default: all cores)");
    cmd->add_option("--slots", args->slots, "bricks in flight (default: 2 per thread + 2; with --backend cuda 2 per stream + 2)");
    cmd->add_option("--memory", args->memory, "memory budget; the volume is held in memory when it fits half of it")->capture_default_str();
    cmd->add_option("--partition", args->partition, "pixels among ranks: round-robin (pixel % ranks) or tiles (64^2 tiles dealt round-robin)")
        ->capture_default_str();
    cmd->add_option("--assign", args->assign, "bricks among ranks: kd (k-d split of the brick grid) or round-robin")
        ->capture_default_str();
    cmd->add_option("--batch", args->batch, "fragment batch size sent to another rank (bytes, K/M/G)")->capture_default_str();
    cmd->add_flag("--jitter", args->jitter, "offset each pixel's sample grid by a hash of the pixel (banding at coarse steps becomes noise)");
    cmd->add_flag("--preintegrate", args->preintegrate,
                  "DVR: pre-integrated transfer function (keeps narrow opacity spikes at coarse steps)");
    cmd->add_option("--max-error", args->maxError,
                    "choose the cheapest --step and --lod whose p99 error vs the reference stays under E (1 = full scale; 0.0039 = 1/255)");
    cmd->add_option("--backend", args->backend, "where bricks are cast: auto (CUDA when a GPU is visible), cpu or cuda")
        ->capture_default_str();
    cmd->add_option("--streams", args->streams, "CUDA streams that brick batches rotate over")->capture_default_str();
    cmd->add_option("--gpu-memory", args->gpuMemory, "device memory the CUDA backend may use (bytes, K/M/G; 0: 80% of free)")
        ->capture_default_str();
    cmd->add_option("--reduce-on", args->reduceOn, "CUDA: composite fragments on the gpu or the cpu (auto: gpu with one rank)")
        ->capture_default_str();
    cmd->add_option("--device", args->device, "CUDA device index (default: the local rank index modulo the devices)");
    cmd->add_flag("--no-empty-skip", args->noEmptySkip, "cast every brick and sample, even where the TF is transparent or behind terminated rays (same image, slower)");
    cmd->add_option("--packet-lanes", args->packetLanes,
                    "benchmarks: CPU DVR packet width, 8 (AVX2) or 16 (AVX-512 where the CPU has it); default the widest (same image)")
        ->group("Benchmark options");
    cmd->add_option("--read-ahead", args->readAhead,
                    "benchmarks: CUDA, bricks whose chunks are decoded ahead of the batch being cast (0: none; default about one per thread)")
        ->group("Benchmark options");
    // Failure handling under test (tests/mpi): not for users, so not listed.
    cmd->add_option("--test-fault", args->testFault, "RANK:throw|kill|hang")->group("");
    cmd->add_flag("--allow-external-files", args->allowExternalFiles,
                  "read files the input refers to (a sidecar's file, an NRRD data file, HDF5 external storage) outside its folder");
    cmd->add_option("--h5-chunk-reads", args->chunkReads,
                    "benchmarks: how HDF5 chunks are read, mapped (default), pread or locked (H5Dread_chunk under the HDF5 mutex)")
        ->group("Benchmark options");
}

PreparedRender prepareRender(const RenderArgs& a, int rank, const char* command)
{
    PreparedRender p;
    if (a.threads > 0)
        p.threads = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, std::size_t(a.threads));

    storage::OpenOptions open;
    if (!a.dims.empty()) open.dims = storage::parseIndex3(a.dims, "--dims");
    if (!a.dtype.empty()) open.dtype = storage::parseDType(a.dtype);
    open.allowExternalFiles = a.allowExternalFiles;
    if (a.chunkReads == "pread") open.chunkReads = storage::ChunkReads::Pread;
    else if (a.chunkReads == "locked") open.chunkReads = storage::ChunkReads::Locked;
    else if (a.chunkReads != "mapped") throw InputError("--h5-chunk-reads must be mapped, pread or locked");

    stages::RenderOptions& o = p.options;
    o.technique = stages::techniqueNamed(a.mode);
    if (!a.iso.empty()) {
        auto* iso = std::get_if<hd::Iso>(&o.technique);
        if (!iso) throw InputError("--iso applies to --mode iso");
        std::size_t at = 0;
        while (at <= a.iso.size()) {
            const std::size_t comma = std::min(a.iso.find(',', at), a.iso.size());
            if (iso->count == hd::kMaxIsoValues) throw InputError("--iso takes at most 8 values");
            iso->values[iso->count++] = float(parseDoubles<1>(a.iso.substr(at, comma - at), "--iso")[0]);
            at = comma + 1;
        }
    }
    const bool lightingGiven = a.ambient || a.diffuse || a.specular || a.specularPower;
    if (a.shade || lightingGiven) {
        hd::Lighting lighting;
        const auto coefficient = [](const std::optional<double>& v, const char* name, float fallback) {
            if (!v) return fallback;
            if (!(*v >= 0) || !std::isfinite(*v)) throw InputError(std::string(name) + " must be a number >= 0");
            return float(*v);
        };
        lighting.ambient = coefficient(a.ambient, "--ambient", lighting.ambient);
        lighting.diffuse = coefficient(a.diffuse, "--diffuse", lighting.diffuse);
        lighting.specular = coefficient(a.specular, "--specular", lighting.specular);
        lighting.power = coefficient(a.specularPower, "--specular-power", lighting.power);
        if (!a.shade && !std::holds_alternative<hd::Iso>(o.technique))
            throw InputError("--ambient, --diffuse, --specular and --specular-power need --shade (or --mode iso)");
        o.technique = stages::litTechnique(o.technique, lighting);
    }
    stages::validateTechnique(o.technique);
    o.packetLanes = a.packetLanes;
    if (a.readAhead >= 0) o.readAheadBricks = std::size_t(a.readAhead);
    if (!a.testFault.empty()) {
        using K = stages::RenderOptions::TestFault::Kind;
        const std::size_t colon = a.testFault.find(':');
        const std::string kind = colon == std::string::npos ? "" : a.testFault.substr(colon + 1);
        int faultRank = -1;
        const auto [end, err] = std::from_chars(a.testFault.data(), a.testFault.data() + std::min(colon, a.testFault.size()), faultRank);
        if (err != std::errc() || end != a.testFault.data() + colon || faultRank < 0 || (kind != "throw" && kind != "kill" && kind != "hang"))
            throw InputError("--test-fault must be RANK:throw, RANK:kill or RANK:hang");
        o.testFault = {kind == "throw" ? K::Throw : kind == "kill" ? K::Kill : K::Hang, faultRank};
    }
    o.camera.width = a.width;
    o.camera.height = a.height;
    o.camera.azimuth = a.azimuth;
    o.camera.elevation = a.elevation;
    o.camera.zoom = a.zoom;
    o.camera.dolly = a.dolly;
    o.camera.parallel = a.ortho;
    o.transferFunction = stages::loadTransferFunction(a.tf);
    if (!a.tfRange.empty()) {
        const auto r = parseDoubles<2>(a.tfRange, "--tf-range");
        o.tfRange = std::make_pair(r[0], r[1]);
    }
    if (a.opacityUnit != 0) o.opacityUnit = a.opacityUnit;
    o.step = a.step;
    o.ert = a.ert;
    if (a.ertScope == "ray") o.ertPerRay = true;
    else if (a.ertScope != "fragment") throw InputError("--ert-scope must be fragment or ray, got '" + a.ertScope + "'");
    o.brickSize = a.brick;
    o.brickAuto = !a.brickGiven;
    o.slots = a.slots;
    o.skipEmpty = !a.noEmptySkip;
    o.reference = a.reference;
    o.jitter = a.jitter;
    o.preintegrate = a.preintegrate;
    if (!a.spacing.empty()) o.spacing = storage::parseVec3(a.spacing, "--spacing", true);
    if (!a.origin.empty()) o.origin = storage::parseVec3(a.origin, "--origin", false);
    p.background = storage::parseVec3(a.background, "--background", false);
    if (a.partition == "round-robin") o.partition = pipeline::KeyPartition::Kind::RoundRobin;
    else if (a.partition == "tiles") o.partition = pipeline::KeyPartition::Kind::Tiles;
    else throw InputError("--partition must be round-robin or tiles, got '" + a.partition + "'");
    if (a.assign == "kd") o.assign = stages::RenderOptions::BrickAssign::Kd;
    else if (a.assign == "round-robin") o.assign = stages::RenderOptions::BrickAssign::RoundRobin;
    else throw InputError("--assign must be kd or round-robin, got '" + a.assign + "'");
    o.batchBytes = std::size_t(parseBytes(a.batch, "--batch"));
    if (a.backend == "auto") o.backend = stages::RenderOptions::Backend::Auto;
    else if (a.backend == "cpu") o.backend = stages::RenderOptions::Backend::Cpu;
    else if (a.backend == "cuda") o.backend = stages::RenderOptions::Backend::Cuda;
    else throw InputError("--backend must be auto, cpu or cuda, got '" + a.backend + "'");
    if (a.reduceOn == "auto") o.reduceOn = stages::RenderOptions::ReduceOn::Auto;
    else if (a.reduceOn == "cpu") o.reduceOn = stages::RenderOptions::ReduceOn::Cpu;
    else if (a.reduceOn == "gpu") o.reduceOn = stages::RenderOptions::ReduceOn::Gpu;
    else throw InputError("--reduce-on must be auto, cpu or gpu, got '" + a.reduceOn + "'");
    o.streams = a.streams;
    o.gpuMemoryBytes = std::size_t(parseBytes(a.gpuMemory, "--gpu-memory"));
    if (a.device < -1) throw InputError("--device must be a device index");
    o.gpuDevice = a.device;

    if (a.frames < 1 || a.frames > 100000) throw InputError("--frames must be in [1, 100000]");
    const std::uint64_t memory = parseBytes(a.memory, "--memory");
    // A brick store is named by its file alone (or file:/levels/K, an ordinary dataset).
    if (a.input.find(":/") == std::string::npos && storage::isBrickStore(a.input)) {
        p.store = storage::openStore(a.input, {{}, {}, open.allowExternalFiles, open.chunkReads});
        p.volume = std::move(p.store->levels[0]);
        if (!a.brickGiven) o.brickSize = p.store->chunk; // bricks = chunks: statistics apply
        o.store = p.store.get();
    } else {
        p.volume = storage::openVolume(a.input, open);
    }
    std::vector<pipeline::ReadFile> reads{{storage::splitVolumeSpec(a.input).file, ""}, {a.tf, ""}};
    for (const std::string& f : p.volume->info().files) reads.push_back({f, a.input});
    for (const std::string& f : a.otherInputs) reads.push_back({f, ""});
    pipeline::checkOutputs(reads, a.outputs); // before any work (--max-error below renders)
    if (rank == 0 && p.volume->info().readPath.find("slower") != std::string::npos)
        std::fprintf(stderr, "voxstream %s: note: %s: read through %s\n", command, a.input.c_str(), p.volume->info().readPath.c_str());
    o.lod = -1;
    if (a.lod != "auto") { // an integer, parsed as one: a double cast to int is undefined past INT_MAX
        int level = -1;
        const auto [end, err] = std::from_chars(a.lod.data(), a.lod.data() + a.lod.size(), level);
        if (err != std::errc() || end != a.lod.data() + a.lod.size() || level < 0 || level > 64)
            throw InputError("--lod must be auto or a level number, got '" + a.lod + "'");
        o.lod = level;
    }
    o.lodPixels = a.lodPixels;
    // Hold the volume in memory (as assembled bricks) when it fits half the budget: later
    // frames then read no file.
    // Otherwise bricks stream through a chunk cache of a quarter of it.
    p.resident = std::uint64_t(p.volume->info().voxelCount()) * sizeof(float) <= memory / 2;
    // Chunk caches: room for the reuse window (chunkReuseBytes) where the budget allows, so
    // that chunks decode once a frame (the first frame, for a resident volume); at least a
    // quarter of the budget (a sixteenth per coarser level) when streaming.
    const auto cacheFor = [&](const storage::VolumeInfo& info, std::uint64_t least, std::uint64_t most) {
        return std::size_t(std::max<std::uint64_t>({least, std::min(chunkReuseBytes(info), most), 64ull << 20}));
    };
    const std::uint64_t room = p.resident ? memory / 2 : memory * 3 / 4; // (resident: half holds the bricks)
    const std::size_t level0 = cacheFor(p.volume->info(), p.resident ? 0 : memory / 4, room);
    p.volume->setCacheCapacity(level0);
    if (p.resident) o.brickCacheBytes = std::size_t(memory / 2); // bricks assembled once, kept for every frame
    if (p.store)
        for (std::size_t k = 1; k < p.store->levels.size(); ++k)
            p.store->levels[k]->setCacheCapacity(cacheFor(p.store->levels[k]->info(), p.resident ? 0 : memory / 16, room / 4));
    if (rank == 0 && chunkReuseBytes(p.volume->info()) > level0)
        std::fprintf(stderr, "voxstream %s: note: %s: a %llu MiB chunk cache (from --memory) is under the %llu MiB that decodes "
                     "each chunk once a frame; chunks at brick faces decode again (raise --memory)\n",
                     command, a.input.c_str(), (unsigned long long)(level0 >> 20),
                     (unsigned long long)(chunkReuseBytes(p.volume->info()) >> 20));
    if (a.maxError != 0) {
        if (a.reference) throw InputError("--max-error and --reference exclude each other");
        // (it calibrates on renders that must not vary with timing)
        if (o.ertPerRay) throw InputError("--max-error and --ert-scope ray exclude each other");
        if (!(a.maxError > 0 && a.maxError <= 1)) throw InputError("--max-error must be in (0, 1] (e.g. 0.0039 for 1/255)");
        // Every rank calibrates alike (deterministic renders), so they agree without talking.
        const stages::MaxErrorChoice choice = stages::chooseForMaxError(*p.volume, o, a.maxError);
        o.step = choice.step;
        o.ert = choice.ert;
        if (o.store) o.lod = choice.lod;
        if (rank == 0) std::fprintf(stderr, "voxstream %s: --max-error %g: %s\n", command, a.maxError, stages::describe(choice).c_str());
    }
    return p;
}

} // namespace vx::cli
