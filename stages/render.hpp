/// @file stages/render.hpp
/// @brief One frame: plan -> read -> map -> partition -> sort -> reduce -> stitch, through
///        pipeline::MapReduce. Host compilers only.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "pipeline/mapreduce_stats.hpp"
#include "pipeline/partition.hpp"
#include "pipeline/trace.hpp"
#include "pipeline/transport.hpp"
#include "stages/camera.hpp"
#include "stages/frame_plan.hpp"
#include "stages/image_io.hpp"
#include "stages/render_stats.hpp"
#include "stages/technique.hpp"
#include "stages/transfer_function.hpp"
#include "storage/store_reader.hpp"
#include "storage/volume.hpp"

namespace vx::stages {

struct RenderOptions {
    Technique technique = hd::Dvr{};                    ///< how rays are cast and composited (--mode)
    CameraOptions camera;
    TransferFunction transferFunction;                  ///< empty: the built-in "cool-warm"
    std::optional<std::pair<double, double>> tfRange;   ///< default: the data's value range
    double step = 0.5;                                  ///< in units of the smallest spacing
    /// Samples a frame may take at most, counted from its plan before any work (each brick's
    /// footprint times the samples along its diagonal: an upper bound); 0: no bound.
    double maxSamples = 1e11;
    std::optional<double> opacityUnit;                  ///< world units; default VolumeGeometry::defaultOpacityUnit (ParaView's)
    double ert = 0.998;                                 ///< early-termination opacity; 1 disables
    /// CPU DVR (--ert-scope ray): a ray also counts the opacity of the fragments in front of a
    /// brick that this rank has finished (DvrMapper). Fewer samples, the same bound on what is
    /// dropped, but the image may vary with timing and rank count within 1 - ert. Off: each
    /// fragment terminates on its own opacity, and the image is the same for any schedule.
    bool ertPerRay = false;
    int brickSize = 64;                                 ///< voxel cells per brick edge
    /// brickSize is the CLI's default, not asked for: the CUDA backend takes bricks of 128
    /// (a brick store's chunk multiple nearest it), where per-brick host work and fragments
    /// per pixel cost more than the finer culling saves (tools/bench/gpu compares them).
    bool brickAuto = false;
    std::size_t slots = 0;                              ///< bricks in flight; 0: bricksInFlight's default
    std::optional<storage::Vec3d> spacing, origin;      ///< override the file's
    pipeline::KeyPartition::Kind partition = pipeline::KeyPartition::Kind::RoundRobin;
    bool skipEmpty = true; ///< skip bricks and macrocells that map to zero opacity (changes no pixel)
    bool packets = true;   ///< CPU DVR: rays marched in packets where built (changes no pixel)
    /// CPU DVR packets: 8 (AVX2) or 16 (AVX-512, where the CPU has it); 0: the widest the CPU
    /// runs. Benchmarks compare the two (--packet-lanes); the image is the same.
    int packetLanes = 0;
    /// A brick store being rendered (its levels of detail and per-chunk statistics); the
    /// volume given to the Renderer is then its level 0.
    const storage::OpenedStore* store = nullptr;
    int lod = -1;          ///< level of detail: -1 auto (per brick), K >= 0 forces level K
    std::size_t brickCacheBytes = 0; ///< assembled bricks kept across frames (0: none)
    /// Host memory a frame's image and per-pixel buffers may take (stages/memory_budget.hpp);
    /// a frame that needs more is refused before any work. 0: no bound.
    std::uint64_t frameMemoryBytes = 0;
    double lodPixels = 1;  ///< auto: the coarsest level whose voxels cover at most this many pixels
    bool reference = false; ///< CLI: render with stages::renderReference (stages/reference.hpp) instead
    /// Per-pixel offset of the sample grid (hd::jitteredGrid): wood-grain bands at coarse
    /// steps become noise. Off: every ray's first segment is one full step.
    bool jitter = false;
    /// DVR: interior segments from the pre-integrated transfer function (gpu/hd/preintegration.hpp),
    /// which keeps narrow opacity spikes at coarse steps. Widens the apron to ceil(step / 2)
    /// voxels and turns macrocell skipping off (bricks are still skipped).
    bool preintegrate = false;
    // ---- backend: where bricks are cast ----
    enum class Backend { Auto, Cpu, Cuda };
    /// Auto: CUDA when built with it and a device is visible (the CLI's default). The library
    /// defaults to the CPU so that code asking for nothing gets the same bits everywhere.
    Backend backend = Backend::Cpu;
    int streams = 4;                 ///< CUDA streams the brick batches rotate over
    std::size_t gpuMemoryBytes = 0;  ///< device memory the caster may use (0: 80% of free)
    enum class ReduceOn { Auto, Cpu, Gpu };
    ReduceOn reduceOn = ReduceOn::Auto; ///< CUDA: composite on the device (one rank) or on the host
    int gpuDevice = -1;                 ///< -1: the local rank index modulo the visible devices
    /// A progress bar on stderr (rank 0) for frames that load over 256 MiB of voxels.
    bool progress = false;
    /// Record trace spans during render() (stats.stages comes from them). Off only to measure
    /// what tracing costs (voxstream profile --overhead): stats.stages is then empty.
    bool recordSpans = true;

    // ---- ranks (MPI): which rank maps which brick; batch size on the wire ----
    enum class BrickAssign {
        Kd,         ///< k-d split of the brick grid, balanced by the frame's bricks to read
        RoundRobin, ///< position in the frame's front-to-back brick list % ranks
    };
    BrickAssign assign = BrickAssign::Kd;
    std::size_t batchBytes = 1 << 20; ///< fragment batch sent to another rank when it fills

    /// CUDA: bricks whose chunks are decoded ahead of the batch being cast (nullopt: about one
    /// per thread, within a quarter of the chunk cache; 0: none). Benchmarks compare depths.
    std::optional<std::size_t> readAheadBricks;

    /// Failure handling under test (tests/mpi, the CLI's hidden --test-fault): on rank `rank`,
    /// the first brick load of a frame throws, kills the process or hangs, on either backend.
    struct TestFault {
        enum class Kind { None, Throw, Kill, Hang };
        Kind kind = Kind::None;
        int rank = 0;
    };
    TestFault testFault;
};

struct RenderResult {
    ImageRGBA image; ///< complete on rank 0, empty elsewhere
    RenderStats stats;
};

/// Renders frames of one volume with fixed options and any cameras. What does not change
/// between frames is set up once: the value range, the transfer-function table, per-brick
/// value ranges, the MapReduce slots and their buffers.
class Renderer {
public:
    /// Validates the options against the volume (one-line InputError for bad values).
    Renderer(const storage::VolumeSource& volume, const RenderOptions& options, pipeline::Transport& transport);
    ~Renderer();
    Renderer(const Renderer&) = delete;
    Renderer& operator=(const Renderer&) = delete;

    /// One frame. Every rank calls it; the image is gathered to rank 0.
    RenderResult render(const CameraOptions& camera);

    /// Hands a finished frame's image back for the next frame to fill. A 2048x2048 frame is
    /// 64 MiB: a fresh one is a new mapping whose first touch faults every page, which costs
    /// more than the GPU's whole frame (frame loops such as profile recycle it).
    void recycle(ImageRGBA&& image);

private:
    void gatherRankStats(RenderStats& stats); ///< to rank 0 (every rank calls it)
    struct State;
    std::unique_ptr<State> m;
};

/// The grid the options render: the volume's, with options.spacing and origin in place of its own.
/// @throw vx::InputError for a spacing that is not positive and finite, a non-finite origin, an empty volume.
VolumeGeometry volumeGeometry(const storage::VolumeInfo& info, const RenderOptions& options);

/// The checks of options every way of rendering a frame makes before any work (the renderer,
/// the reference): image size, a camera without contradictions, step, opacity unit.
/// @throw vx::InputError naming the option.
void validateFrameOptions(const RenderOptions& options, const VolumeGeometry& volume);

/// The threads a frame runs on: the cores this process may use, or fewer where a
/// tbb::global_control limits them (the CLI's --threads).
int workerThreads();

/// Bricks in flight (MapReduce slots): options.slots, else 2 per worker thread + 2 on the CPU,
/// 2 per stream + 2 on CUDA (one batch being loaded and one on the device per stream).
std::size_t bricksInFlight(const RenderOptions& options, bool cuda);

/// The work a frame's rays would take (checkSamples).
struct SampleWork {
    std::string stepText;        ///< the step as the user set it: "--step 0.5", or the reference's fraction of it
    double minSpacing = 0;
    double diagonal = 0;         ///< the volume's, in world units
    double dt = 0;               ///< the step in world units
    double frameSamples = 0;     ///< the frame's bound (0: only its rays are checked)
    int width = 0, height = 0;
};

/// Refuses, before any work, a frame whose rays would take more than 1e9 samples each
/// (segment indices are 32-bit) or more than options.maxSamples in all, saying what sets them
/// (the step, the smallest spacing and where it came from, the diagonal) and the --step that
/// would fit (naming the spacing as the cause where that step would skip voxels).
void checkSamples(const RenderOptions& options, const SampleWork& work);

/// The value range the transfer function spans: options.tfRange, else the volume's (read whole
/// where no statistics hold it). Values are classified as float32, scaled by a power of two
/// near 1 / (HI - LO): a range whose ends are the same float32, or that is narrower than
/// float32's smallest normal number (its scale would be no float), maps nothing.
/// @throw vx::InputError for such a --tf-range, or one not LO < HI, both finite; such a data
///        range is widened to a unit range about its value, as a constant volume's is.
std::pair<double, double> transferRange(const storage::VolumeSource& volume, const RenderOptions& options);

/// The SampleWork of a frame of volume's (diagonal and spacings from it).
SampleWork sampleWork(const VolumeGeometry& volume, const std::string& stepText, double dt, double frameSamples, int width, int height);

/// One frame with options.camera (a Renderer used once).
RenderResult render(const storage::VolumeSource& volume, const RenderOptions& options,
                    pipeline::Transport& transport);

} // namespace vx::stages
