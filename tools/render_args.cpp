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
#include "stages/camera_file.hpp"
#include "stages/max_error.hpp"
#include "stages/memory_budget.hpp"
#include "stages/transfer_function.hpp"
#include "storage/brick_store.hpp"
#include "storage/dtype.hpp"
#include "storage/progress.hpp"
#include "storage/volume_detail.hpp"
#include "storage/volume_spec.hpp"
#include "tools/cli.hpp"

namespace vx::cli {
namespace {

const Names<storage::ChunkReads>& chunkReadNames()
{
    using C = storage::ChunkReads;
    static const Names<C> names{{"mapped", C::Mapped}, {"pread", C::Pread}, {"locked", C::Locked}};
    return names;
}

/// --mode, with --iso values and --shade and the lighting coefficients.
stages::Technique techniqueFrom(const RenderArgs& a)
{
    stages::Technique technique = stages::techniqueNamed(a.mode);
    if (!a.iso.empty()) {
        auto* iso = std::get_if<hd::Iso>(&technique);
        if (!iso) throw InputError("--iso applies to --mode iso");
        std::size_t at = 0;
        while (at <= a.iso.size()) {
            const std::size_t comma = std::min(a.iso.find(',', at), a.iso.size());
            if (iso->count == hd::kMaxIsoValues) throw InputError("--iso takes at most 8 values");
            double v = 0;
            const char* first = a.iso.data() + at;
            const char* last = a.iso.data() + comma;
            const auto [end, err] = std::from_chars(first, last, v);
            if (first == last || err != std::errc() || end != last || !std::isfinite(v) || std::abs(v) > 3.4e38)
                throw InputError("--iso: '" + printableText(a.iso) + "': values must be finite numbers, comma separated");
            iso->values[iso->count++] = float(v);
            at = comma + 1;
        }
    }
    const bool lightingGiven = a.ambient || a.diffuse || a.specular || a.specularPower;
    if (a.shade || lightingGiven) {
        hd::Lighting lighting;
        const auto coefficient = [](const std::optional<double>& v, const char* name, float fallback) {
            if (!v) return fallback;
            if (!(*v >= 0) || !std::isfinite(*v) || *v > 1e6) throw InputError(std::string(name) + " must be a number in [0, 1e6]");
            return float(*v);
        };
        lighting.ambient = coefficient(a.ambient, "--ambient", lighting.ambient);
        lighting.diffuse = coefficient(a.diffuse, "--diffuse", lighting.diffuse);
        lighting.specular = coefficient(a.specular, "--specular", lighting.specular);
        lighting.power = coefficient(a.specularPower, "--specular-power", lighting.power);
        if (!a.shade && !std::holds_alternative<hd::Iso>(technique))
            throw InputError("--ambient, --diffuse, --specular and --specular-power need --shade (or --mode iso)");
        technique = stages::litTechnique(technique, lighting);
    }
    stages::validateTechnique(technique);
    return technique;
}

/// --test-fault RANK:throw|kill|hang.
stages::RenderOptions::TestFault testFaultFrom(const std::string& text)
{
    using K = stages::RenderOptions::TestFault::Kind;
    const std::size_t colon = text.find(':');
    const std::string kind = colon == std::string::npos ? "" : text.substr(colon + 1);
    int rank = -1;
    const auto [end, err] = std::from_chars(text.data(), text.data() + std::min(colon, text.size()), rank);
    if (err != std::errc() || end != text.data() + colon || rank < 0 || (kind != "throw" && kind != "kill" && kind != "hang"))
        throw InputError("--test-fault must be RANK:throw, RANK:kill or RANK:hang");
    return {kind == "throw" ? K::Throw : kind == "kill" ? K::Kill : K::Hang, rank};
}

} // namespace

const Names<pipeline::KeyPartition::Kind>& partitionNames()
{
    static const Names<pipeline::KeyPartition::Kind> names{{"round-robin", pipeline::KeyPartition::Kind::RoundRobin},
                                                           {"tiles", pipeline::KeyPartition::Kind::Tiles}};
    return names;
}

const Names<stages::RenderOptions::BrickAssign>& assignNames()
{
    using A = stages::RenderOptions::BrickAssign;
    static const Names<A> names{{"kd", A::Kd}, {"round-robin", A::RoundRobin}};
    return names;
}

pipeline::TransportOptions transportOptions(const RenderArgs& a)
{
    pipeline::TransportOptions t;
    t.peerTimeoutS = a.mpiTimeoutS;
    return t;
}

void addRenderOptions(CLI::App* cmd, const std::shared_ptr<RenderArgs>& args)
{
    using O = stages::RenderOptions;
    cmd->add_option("input", args->input, "file.h5:/dataset, a raw file (with its .json sidecar or --dims/--dtype), or a sidecar .json")
        ->required();
    addParsed(cmd, "--dims", args->dims, parseIndex3, "raw input: X,Y,Z voxels")->type_name("X,Y,Z");
    addChoice(cmd, "--dtype", args->dtype, dtypeNames(), "raw input: the voxel type", canonicalDType);
    addGeometryOptions(cmd, args->spacing, args->origin);
    addTimeOption(cmd, args->timeStep);
    cmd->add_option("--width", args->width, "image width in pixels")->capture_default_str();
    cmd->add_option("--height", args->height, "image height in pixels")->capture_default_str();
    cmd->add_option("--azimuth", args->azimuth, "degrees about the view-up through the focal point, as ParaView's camera (turns the camera once it is set up)")
        ->capture_default_str();
    cmd->add_option("--elevation", args->elevation, "degrees about the camera's right axis, as ParaView's camera, after --azimuth")
        ->capture_default_str();
    cmd->add_option("--roll", args->roll, "degrees about the view direction, as ParaView's camera, after --elevation")->capture_default_str();
    cmd->add_option("--zoom", args->zoom, "zoom factor (> 1 magnifies: divides the view angle, or the parallel scale with --ortho)")
        ->capture_default_str();
    cmd->add_option("--dolly", args->dolly, "move the camera toward the focal point (distance / dolly; large values put it inside the volume)")
        ->capture_default_str();
    cmd->add_flag("--ortho", args->ortho, "parallel projection (parallel scale = bounding-sphere radius, or the --camera file's)");
    using V = stages::ViewAxis;
    addChoice(cmd, "--view", args->view,
              Names<V>{{"+x", V::PlusX}, {"-x", V::MinusX}, {"+y", V::PlusY}, {"-y", V::MinusY}, {"+z", V::PlusZ}, {"-z", V::MinusZ}},
              "start from ParaView's toolbar view: look along that axis (+x: looking down +x, from the -x side) with "
              "view-up +z (x, y) or +y (z), fitted to the bounds; default -z with view-up +y");
    const auto world = [](std::string_view t) { return parseVec3(t, -storage::detail::kMaxCoordinate, storage::detail::kMaxCoordinate); };
    addParsed(cmd, "--position", args->position, world, "X,Y,Z camera position in world coordinates (ParaView's CameraPosition)")
        ->type_name("X,Y,Z");
    addParsed(cmd, "--focal-point", args->focalPoint, world, "X,Y,Z point looked at, world coordinates (ParaView's CameraFocalPoint)")
        ->type_name("X,Y,Z");
    addParsed(cmd, "--view-up", args->viewUp, world, "X,Y,Z up direction (ParaView's CameraViewUp; made orthogonal to the view direction)")
        ->type_name("X,Y,Z");
    cmd->add_option("--view-angle", args->viewAngle, "vertical view angle in degrees, in (0, 180) (default 30, ParaView's; the --camera file's with --camera); "
                    "the camera is fitted to the bounds at 30 degrees, as ParaView's reset, and not moved for it");
    cmd->add_option("--camera", args->cameraFile,
                    "start from a ParaView camera file (.pvcc, as its Save Camera writes): position, focal point, view-up, view "
                    "angle, parallel scale and projection")
        ->type_name("FILE");
    for (const char* name : {"--azimuth", "--elevation", "--roll", "--zoom", "--dolly", "--ortho", "--view", "--position", "--focal-point",
                             "--view-up", "--view-angle", "--camera"})
        cmd->get_option(name)->group("Camera options");
    cmd->footer("Camera, as ParaView's: --camera FILE or --view AXIS sets the starting camera (default: looking down -z, view-up +y, "
                "fitted to the bounds); --position, --focal-point and --view-up replace those parts of it (as setting ParaView's "
                "CameraPosition, CameraFocalPoint, CameraViewUp; no refit); then --azimuth, --elevation and --roll turn it, in "
                "that order, and --dolly and --zoom apply. A position at the focal point or a view-up along the view direction "
                "is refused.\n");
    cmd->add_option("--tf", args->tf,
                    "transfer function: grayscale, viridis, cool-warm, ... or a ParaView preset .json (FILE:NAME picks a preset "
                    "of a collection by its Name; Step and indexed presets included)")
        ->capture_default_str();
    cmd->add_option_function<std::string>(
           "--tf-range",
           [args](const std::string& t) {
               args->tfRangePreset = t == "preset";
               if (args->tfRangePreset) args->tfRange.reset();
               else args->tfRange = parseRange(t).value.value();
           },
           "LO,HI data values the transfer function spans (default: the data's range); preset: the preset file's own range "
           "(ParaView's use preset range, for presets in data units such as Hounsfield)")
        ->check(CLI::Validator([](std::string& t) { return t == "preset" ? std::string() : parseRange(t).error; }, std::string()))
        ->type_name("LO,HI|preset");
    cmd->add_option("--opacity-unit", args->opacityUnit,
                    "distance over which the TF opacity applies, world units (default ParaView's: the bounds' diagonal over the "
                    "cube root of the number of cells)");
    cmd->add_option("--step", args->step, "sample step in units of the smallest spacing (default 0.5; 0.25 with --shade)");
    cmd->add_option("--max-samples", args->maxSamples,
                    "samples a frame may take, counted from its plan before any work (every pixel of a brick's footprint across the "
                    "brick's diagonal: an upper bound); a frame over it is refused, saying the --step that fits")
        ->check(CLI::PositiveNumber)
        ->type_name("N")
        ->default_str("1e11");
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
    cmd->add_option("--iso", args->iso, "--mode iso: V[,V2,...] the isosurface values (up to 8), in data units")->type_name("V[,V2...]");
    cmd->add_option("--ert", args->ert, "early ray termination opacity; 1 disables it")->capture_default_str();
    addChoice(cmd, "--ert-scope", args->ertPerRay, Names<bool>{{"fragment", false}, {"ray", true}},
              "fragment: each brick's fragment terminates on its own opacity (the image is the same for any schedule; bricks are "
              "left unread as occluded only behind a brick whose own opacity reached --ert, so a medium that grows opaque across "
              "bricks occludes none); "
              "ray (CPU DVR): also counting the bricks in front already cast, fewer samples, the image varies within 1 - ert");
    cmd->add_option_function<int>(
           "--brick", [args](int v) { args->brick = v, args->brickGiven = true; },
           "voxels per brick edge (default: 64 on the CPU, 128 on CUDA; for a brick store its chunk, on CUDA the chunk's multiple nearest 128)");
    addParsed(cmd, "--lod", args->lod, [](std::string_view t) { return parseAutoOrInt(t, 0, 64); },
              "level of detail of a brick store: auto (per brick) or a level number, 0..64 (0 = full)")
        ->type_name("auto|LEVEL")
        ->default_str("auto");
    cmd->add_option("--lod-pixels", args->lodPixels, "auto LOD: the coarsest level whose voxels cover at most this many pixels")
        ->capture_default_str();
    addParsed(cmd, "--background", args->background,
              [](std::string_view t) -> Parsed<std::optional<storage::Vec3d>> {
                  if (t == "none") return {std::optional<storage::Vec3d>(), {}};
                  Parsed<storage::Vec3d> rgb = parseVec3(t, 0, 1);
                  if (!rgb.value) return {std::nullopt, rgb.error + " (or none)"};
                  return {std::optional<storage::Vec3d>(*rgb.value), {}};
              },
              "R,G,B in [0,1] under the PNG; none: an RGBA PNG with the image's transparency (straight alpha, not "
              "premultiplied, as PNG defines it)")
        ->type_name("R,G,B|none")
        ->default_str("0,0,0");
    // Past the cores TBB adds no workers to the frame's arena, and a huge limit makes it size
    // its thread tables for that many (2^31 was killed for memory).
    cmd->add_option("--threads", args->threads, "worker threads (default 0: all cores; more than the cores add none)")->check(CLI::Range(0, 4096));
    // Each slot holds a brick and its fragments, and on CUDA a batch with its own pinned staging
    // (about 32 MiB), allocated up front: the default is a few per thread or stream.
    cmd->add_option("--slots", args->slots, "bricks in flight (default: 2 per thread + 2; with --backend cuda 2 per stream + 2)")
        ->check(CLI::Range(1, 1024));
    addParsed(cmd, "--memory", args->memoryBytes, parseBytes,
              "memory budget (bytes, K/M/G/T), per rank: first the frame's image and per-pixel buffers (about 100 bytes a pixel; "
              "a frame that needs more is refused, saying what fits), then the volume: held in memory when its float32 copy fits "
              "half of what is left, else streamed through chunk caches of a quarter to three quarters of it. Not counted: the "
              "fragments (about 72 bytes per pixel per brick its ray takes something from) and the --slots bricks in flight")
        ->type_name("SIZE")
        ->default_str("1G");
    addChoice(cmd, "--partition", args->partition, partitionNames(),
              "pixels among ranks: round-robin (pixel % ranks) or tiles (64^2 tiles dealt round-robin)");
    addChoice(cmd, "--assign", args->assign, assignNames(), "bricks among ranks: kd (k-d split of the brick grid) or round-robin");
    addParsed(cmd, "--batch", args->batchBytes, parseBytes, "fragment batch size sent to another rank (bytes, K/M/G)")
        ->type_name("SIZE")
        ->default_str("1M");
    cmd->add_option("--mpi-timeout", args->mpiTimeoutS,
                    "MPI: seconds a rank waits for a silent peer before the job ends (0: no watchdog; mpirun ends a job whose "
                    "rank died)")
        ->check(CLI::Range(0, 86400))
        ->capture_default_str();
    cmd->add_flag("--jitter", args->jitter, "offset each pixel's sample grid by a hash of the pixel (banding at coarse steps becomes noise)");
    cmd->add_flag("--preintegrate", args->preintegrate,
                  "DVR: pre-integrated transfer function (keeps narrow opacity spikes at coarse steps)");
    cmd->add_option("--max-error", args->maxError,
                    "choose the cheapest --step and --lod whose p99 error vs the reference stays under E (1 = full scale; 0.0039 = 1/255). "
                    "Calibrates on a smaller frame of the same view: the reference there, then each level's steps from 4 down to 0.125 "
                    "until one is within 3/4 of E; the frame is as large as about 8 renders of the full frame allow (16 to 128 pixels a "
                    "side), ert raised to 1 - E/4");
    addChoice(cmd, "--backend", args->backend, Names<O::Backend>{{"auto", O::Backend::Auto}, {"cpu", O::Backend::Cpu}, {"cuda", O::Backend::Cuda}},
              "where bricks are cast: auto (CUDA when a GPU is visible), cpu or cuda");
    cmd->add_option("--streams", args->streams, "CUDA streams that brick batches rotate over")->capture_default_str();
    addParsed(cmd, "--gpu-memory", args->gpuMemoryBytes, parseBytes, "device memory the CUDA backend may use (bytes, K/M/G; 0: 80% of free)")
        ->type_name("SIZE")
        ->default_str("0");
    addChoice(cmd, "--reduce-on", args->reduceOn, Names<O::ReduceOn>{{"auto", O::ReduceOn::Auto}, {"cpu", O::ReduceOn::Cpu}, {"gpu", O::ReduceOn::Gpu}},
              "CUDA: composite fragments on the gpu or the cpu (auto: gpu with one rank)");
    cmd->add_option("--device", args->device, "CUDA device index (default: the local rank index modulo the devices)")
        ->check(CLI::Range(0, 1023));
    cmd->add_flag("--no-empty-skip", args->noEmptySkip, "read and cast every brick, even those the TF shows nothing of and those behind rays that already terminated, and "
                  "sample where the TF is transparent (same image, slower); rays still stop where they terminate (--ert 1 lets them go on)");
    cmd->add_flag("--allow-external-files", args->allowExternalFiles,
                  "read files the input refers to (a sidecar's file, an NRRD data file, HDF5 external storage) outside its folder");
    addChoice(cmd, "--h5-chunk-reads", args->chunkReads, chunkReadNames(),
              "benchmarks: how HDF5 chunks are read, mapped (default), pread, or locked (H5Dread_chunk under the HDF5 mutex)")
        ->group("Benchmark options");
    cmd->add_option("--packet-lanes", args->packetLanes,
                    "benchmarks: CPU DVR packet width, 8 (AVX2) or 16 (AVX-512 where the CPU has it); default the widest (same image)")
        ->check(CLI::IsMember({0, 8, 16}))
        ->group("Benchmark options");
    cmd->add_option("--read-ahead", args->readAhead,
                    "benchmarks: CUDA, bricks whose chunks are decoded ahead of the batch being cast (default about one per thread)")
        ->check(CLI::Range(0, 4096))
        ->group("Benchmark options");
    // Failure handling under test (tests/mpi): not for users, so not listed.
    cmd->add_option("--test-fault", args->testFault, "RANK:throw|kill|hang")->group("");
}

PreparedRender prepareRender(const RenderArgs& a, int rank, const char* command)
{
    PreparedRender p;
    if (a.threads > 0)
        p.threads = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, std::size_t(a.threads));

    storage::OpenOptions open;
    open.dims = a.dims;
    open.dtype = a.dtype;
    open.allowExternalFiles = a.allowExternalFiles;
    open.chunkReads = a.chunkReads;
    open.timeStep = a.timeStep;

    stages::RenderOptions& o = p.options;
    o.technique = techniqueFrom(a);
    o.packetLanes = a.packetLanes;
    if (a.readAhead) o.readAheadBricks = std::size_t(*a.readAhead);
    if (!a.testFault.empty()) o.testFault = testFaultFrom(a.testFault);
    o.camera.width = a.width;
    o.camera.height = a.height;
    o.camera.azimuth = a.azimuth;
    o.camera.elevation = a.elevation;
    o.camera.roll = a.roll;
    o.camera.zoom = a.zoom;
    o.camera.dolly = a.dolly;
    o.camera.view = a.view;
    const auto vec = [](const std::optional<storage::Vec3d>& v) -> std::optional<hd::Vec3d> {
        if (!v) return std::nullopt;
        return hd::Vec3d{(*v)[0], (*v)[1], (*v)[2]};
    };
    o.camera.position = vec(a.position);
    o.camera.focalPoint = vec(a.focalPoint);
    o.camera.viewUp = vec(a.viewUp);
    o.camera.viewAngle = a.viewAngle;
    if (!a.cameraFile.empty()) o.camera.saved = stages::readCameraFile(a.cameraFile);
    o.camera.parallel = a.ortho || (o.camera.saved && o.camera.saved->parallel);
    o.transferFunction = stages::loadTransferFunction(a.tf);
    o.tfRange = a.tfRange;
    if (a.tfRangePreset) {
        if (!o.transferFunction.ownRange())
            throw InputError("--tf-range preset: " + a.tf +
                             (o.transferFunction.source.empty() ? " is a built-in, which has no range of its own"
                                                                : " has no range of its own (its points sit at one value, or it is "
                                                                  "indexed without Annotations)"));
        o.tfRange = o.transferFunction.ownRange();
        o.transferFunction = o.transferFunction.onOwnRange();
    }
    if (a.opacityUnit != 0) o.opacityUnit = a.opacityUnit;
    o.step = a.step.value_or(stages::defaultStep(o.technique));
    o.maxSamples = a.maxSamples;
    o.ert = a.ert;
    o.ertPerRay = a.ertPerRay;
    o.brickSize = a.brick;
    o.brickAuto = !a.brickGiven;
    o.slots = a.slots;
    o.skipEmpty = !a.noEmptySkip;
    o.reference = a.reference;
    o.jitter = a.jitter;
    o.preintegrate = a.preintegrate;
    o.spacing = a.spacing;
    o.origin = a.origin;
    if (a.background) p.background = std::array<float, 3>{float((*a.background)[0]), float((*a.background)[1]), float((*a.background)[2])};
    else p.background.reset();
    o.partition = a.partition;
    o.assign = a.assign;
    o.batchBytes = std::size_t(a.batchBytes);
    o.backend = a.backend;
    o.reduceOn = a.reduceOn;
    o.streams = a.streams;
    o.gpuMemoryBytes = std::size_t(a.gpuMemoryBytes);
    o.gpuDevice = a.device;

    // A brick store is named by its file alone (or file:/levels/K, an ordinary dataset).
    if (a.input.find(":/") == std::string::npos && storage::isBrickStore(a.input)) {
        p.store = storage::openStore(a.input, open);
        p.volume = std::move(p.store->levels[0]);
        if (!a.brickGiven) o.brickSize = p.store->chunk; // bricks = chunks: statistics apply
        o.store = p.store.get();
    } else {
        p.volume = storage::openVolume(a.input, open);
    }
    std::vector<pipeline::ReadFile> reads{{storage::splitVolumeSpec(a.input).file, ""}};
    if (const stages::TransferFunctionSpec tf = stages::splitTransferFunctionSpec(a.tf); !tf.file.empty()) reads.push_back({tf.file, ""});
    if (!a.cameraFile.empty()) reads.push_back({a.cameraFile, ""});
    for (const std::string& f : p.volume->info().files) reads.push_back({f, a.input});
    for (const std::string& f : a.otherInputs) reads.push_back({f, ""});
    pipeline::checkOutputs(reads, a.outputs); // before any work (--max-error below renders)
    if (rank == 0 && p.volume->info().readPath.find("slower") != std::string::npos)
        note(command, a.input + ": read through " + p.volume->info().readPath);
    o.lod = a.lod;
    o.lodPixels = a.lodPixels;
    // --memory: the frame's buffers first (a frame that cannot have them is refused here),
    // then the volume held in memory or the chunk caches it streams through.
    std::vector<const storage::VolumeInfo*> levels{&p.volume->info()};
    if (p.store)
        for (std::size_t k = 1; k < p.store->levels.size(); ++k) levels.push_back(&p.store->levels[k]->info());
    const stages::MemoryPlan plan = stages::planMemory(levels, o, a.memoryBytes);
    o.frameMemoryBytes = a.memoryBytes;
    p.resident = plan.resident;
    o.brickCacheBytes = std::size_t(plan.brickCacheBytes);
    p.volume->setCacheCapacity(std::size_t(plan.chunkCache[0]));
    for (std::size_t k = 1; k < levels.size(); ++k) p.store->levels[k]->setCacheCapacity(std::size_t(plan.chunkCache[k]));
    if (rank == 0 && plan.reuseBytes > plan.chunkCache[0])
        note(command, a.input + ": a " + stages::bytesText(plan.chunkCache[0]) + " chunk cache (from --memory) is under the " +
                          stages::bytesText(plan.reuseBytes) +
                          " that decodes each chunk once a frame; chunks at brick faces decode again (raise --memory)");
    if (a.maxError != 0) {
        if (a.reference) throw InputError("--max-error and --reference exclude each other");
        // (it calibrates on renders that must not vary with timing)
        if (o.ertPerRay) throw InputError("--max-error and --ert-scope ray exclude each other");
        if (!(a.maxError > 0 && a.maxError <= 1)) throw InputError("--max-error must be in (0, 1] (e.g. 0.0039 for 1/255)");
        // Every rank calibrates alike (deterministic renders), so they agree without talking.
        stages::RenderOptions calibrated = o; // (its reference, the long part, shows progress on a terminal)
        calibrated.progress = rank == 0 && (a.progress || storage::ProgressBar::stderrIsTerminal());
        const stages::MaxErrorChoice choice = stages::chooseForMaxError(*p.volume, calibrated, a.maxError);
        o.step = choice.step;
        o.ert = choice.ert;
        if (o.store) o.lod = choice.lod;
        if (rank == 0) note(command, "--max-error " + numberText(a.maxError) + ": " + stages::describe(choice));
    }
    return p;
}

} // namespace vx::cli
