/// @file tools/render_args.hpp
/// @brief The render options that `render` and `profile` share: their CLI11 registration and
///        their conversion to stages::RenderOptions plus the opened volume. Host compilers only.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <CLI/CLI.hpp>
#include <tbb/global_control.h>

#include "pipeline/launch.hpp"
#include "stages/render.hpp"
#include "storage/store_reader.hpp"
#include "storage/volume.hpp"
#include "tools/cli_values.hpp"

namespace vx::cli {

/// What the command line says about the scene, camera and pipeline (not about outputs), as
/// typed values: addRenderOptions parses the text (tools/cli_values.hpp).
struct RenderArgs {
    std::string input, output;
    std::optional<storage::Index3> dims;
    std::optional<storage::DType> dtype;
    std::optional<storage::Vec3d> spacing, origin;
    std::optional<std::int64_t> timeStep; ///< --time (storage::OpenOptions::timeStep)
    int width = 512, height = 512;
    double azimuth = 0, elevation = 0, roll = 0, zoom = 1, dolly = 1;
    bool ortho = false;
    std::optional<stages::ViewAxis> view;                   ///< --view +x|-x|...
    std::optional<storage::Vec3d> position, focalPoint, viewUp; ///< world coordinates
    std::optional<double> viewAngle;                        ///< --view-angle (degrees)
    std::string cameraFile;                                 ///< --camera (a ParaView .pvcc)
    std::string tf = "cool-warm";
    std::optional<std::pair<double, double>> tfRange;
    bool tfRangePreset = false; ///< --tf-range preset: the preset's own range
    double opacityUnit = 0;
    std::optional<double> step; ///< --step (default: the technique's, stages::defaultStep)
    std::string mode = "dvr";
    bool shade = false;                            ///< --shade
    std::optional<double> ambient, diffuse, specular, specularPower; ///< lighting (defaults: hd::Lighting's)
    std::string iso;                               ///< --iso V[,V2,...]
    double ert = 0.998;
    bool ertPerRay = false; ///< --ert-scope ray
    int brick = 64;
    std::optional<storage::Vec3d> background = storage::Vec3d{0, 0, 0}; ///< nullopt: --background none
    int threads = 0; ///< 0: all cores
    std::size_t slots = 0; ///< 0: the renderer's default
    std::string statsPath;
    bool verbose = false;
    bool progress = false; ///< render: --progress (a bar even when stderr is not a terminal)
    int frames = 1;
    bool noEmptySkip = false;
    bool reference = false; ///< render --reference (stages/reference.hpp)
    bool jitter = false, preintegrate = false;
    double maxSamples = stages::RenderOptions{}.maxSamples; ///< --max-samples
    double maxError = 0; ///< --max-error E (0: off): step and LOD calibrated against the reference (stages/max_error.hpp)
    bool brickGiven = false;
    int lod = -1; ///< -1: auto
    double lodPixels = 1;
    std::uint64_t memoryBytes = std::uint64_t(1) << 30;
    // backend (CUDA)
    stages::RenderOptions::Backend backend = stages::RenderOptions::Backend::Auto;
    stages::RenderOptions::ReduceOn reduceOn = stages::RenderOptions::ReduceOn::Auto;
    std::uint64_t gpuMemoryBytes = 0;
    int streams = 4;
    int device = -1;
    // ranks (MPI)
    pipeline::KeyPartition::Kind partition = pipeline::KeyPartition::Kind::RoundRobin;
    stages::RenderOptions::BrickAssign assign = stages::RenderOptions::BrickAssign::Kd;
    std::uint64_t batchBytes = std::uint64_t(1) << 20;
    int mpiTimeoutS = 0; ///< --mpi-timeout (pipeline::TransportOptions::peerTimeoutS); 0: off
    // files
    bool allowExternalFiles = false; ///< --allow-external-files (storage::OpenOptions)
    storage::ChunkReads chunkReads = storage::ChunkReads::Mapped; ///< --h5-chunk-reads: how benchmarks compare read paths
    /// What the command writes, and reads besides the volume and --tf (set by the command):
    /// prepareRender checks them with pipeline::checkOutputs as soon as the volume is open.
    std::vector<std::string> outputs, otherInputs;
    // benchmarks and tests
    int packetLanes = 0;          ///< --packet-lanes (0: the widest the CPU runs)
    std::optional<int> readAhead; ///< --read-ahead (nullopt: automatic)
    std::string testFault;        ///< hidden --test-fault RANK:throw|kill|hang (tests/mpi)
};

/// The names --partition and --assign take (the stats JSON says them back).
const Names<pipeline::KeyPartition::Kind>& partitionNames();
const Names<stages::RenderOptions::BrickAssign>& assignNames();

/// The transport options the command line asks for (pipeline::processTransport).
pipeline::TransportOptions transportOptions(const RenderArgs& a);

/// Registers INPUT and the scene/camera/pipeline options on `cmd` (not -o, --stats,
/// --frames or -v, whose meaning differs between subcommands).
void addRenderOptions(CLI::App* cmd, const std::shared_ptr<RenderArgs>& args);

/// The opened volume and the options to render it with. Move-only: options.store points
/// into `store`, and `threads` limits TBB for as long as this lives.
struct PreparedRender {
    std::unique_ptr<tbb::global_control> threads;
    std::unique_ptr<storage::OpenedStore> store;
    std::unique_ptr<storage::VolumeSource> volume;
    stages::RenderOptions options;
    stages::Background background = std::array<float, 3>{0, 0, 0};
    bool resident = false; ///< the volume is held in memory as assembled bricks
};

/// Checks what parsing could not (--mode, options that exclude each other; vx::InputError
/// names the option), opens the volume, checks the command's outputs against every file it
/// reads, and sizes its caches from --memory. `command` prefixes the notes printed on rank 0.
/// @throw vx::InputError for bad values or input; vx::Error for other failures.
PreparedRender prepareRender(const RenderArgs& a, int rank, const char* command);

} // namespace vx::cli
