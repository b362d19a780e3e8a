/// @file tools/render_args.hpp
/// @brief The render options that `render` and `profile` share: their CLI11 registration and
///        their conversion to stages::RenderOptions plus the opened volume. Host compilers only.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <tbb/global_control.h>

#include "stages/render.hpp"
#include "storage/store_reader.hpp"
#include "storage/volume.hpp"

namespace vx::cli {

/// What the command line says about the scene, camera and pipeline (not about outputs).
struct RenderArgs {
    std::string input, output;
    std::string dims, dtype, spacing, origin;
    int width = 512, height = 512;
    double azimuth = 0, elevation = 0, zoom = 1, dolly = 1;
    bool ortho = false;
    std::string tf = "cool-warm", tfRange;
    double opacityUnit = 0;
    double step = 0.5;
    std::string mode = "dvr";
    bool shade = false;                            ///< --shade
    std::optional<double> ambient, diffuse, specular, specularPower; ///< lighting (defaults: hd::Lighting's)
    std::string iso;                               ///< --iso V[,V2,...]
    double ert = 0.998;
    std::string ertScope = "fragment";
    int brick = 64;
    std::string background = "0,0,0";
    int threads = 0;
    std::size_t slots = 0;
    std::string statsPath;
    bool verbose = false;
    bool progress = false; ///< render: --progress (a bar even when stderr is not a terminal)
    int frames = 1;
    bool noEmptySkip = false;
    bool reference = false; ///< render --reference (stages/reference.hpp)
    bool jitter = false, preintegrate = false;
    double maxError = 0; ///< --max-error E (0: off): step and LOD calibrated against the reference (stages/max_error.hpp)
    bool brickGiven = false;
    std::string lod = "auto";
    double lodPixels = 1;
    std::string memory = "1G";
    // backend (CUDA)
    std::string backend = "auto", reduceOn = "auto", gpuMemory = "0";
    int streams = 4;
    int device = -1;
    // ranks (MPI)
    std::string partition = "round-robin", assign = "kd", batch = "1M";
    // benchmarks and tests
    int packetLanes = 0;       ///< --packet-lanes (0: the widest the CPU runs)
    int readAhead = -1;        ///< --read-ahead (-1: automatic)
    std::string testFault;     ///< hidden --test-fault RANK:throw|kill|hang (tests/mpi)
    // files
    bool allowExternalFiles = false;   ///< --allow-external-files (storage::OpenOptions)
    std::string chunkReads = "mapped"; ///< --h5-chunk-reads: how benchmarks compare read paths
    /// What the command writes, and reads besides the volume and --tf (set by the command):
    /// prepareRender checks them with pipeline::checkOutputs as soon as the volume is open.
    std::vector<std::string> outputs, otherInputs;
};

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
    std::array<double, 3> background{0, 0, 0};
    bool resident = false; ///< the volume is held in memory as assembled bricks
};

/// Validates the arguments (vx::InputError names the option), opens the volume, checks the
/// command's outputs against every file it reads, and sizes its caches from --memory. `command` prefixes the notes printed on rank 0.
/// @throw vx::InputError for bad values or input; vx::Error for other failures.
PreparedRender prepareRender(const RenderArgs& a, int rank, const char* command);

} // namespace vx::cli
