#include "stages/render.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstring>
#include <limits>
#include <numeric>
#include <thread>
#include <type_traits>
#include <variant>

#include <tbb/global_control.h>
#include <tbb/info.h>
#include <tbb/parallel_for.h>

#include "gpu/device.hpp"
#include "pipeline/error.hpp"
#include "pipeline/launch.hpp"
#include "pipeline/mapreduce.hpp"
#include "stages/brick_source.hpp"
#include "stages/cpu/mappers.hpp"
#include "stages/cpu/ray_table.hpp"
#include "stages/frame_plan.hpp"
#include "stages/gpu_stage.hpp"
#include "stages/macrocells.hpp"
#include "stages/memory_budget.hpp"
#include "stages/transfer_table.hpp"

namespace vx::stages {
namespace {

namespace trace = pipeline::trace;

} // namespace

VolumeGeometry volumeGeometry(const storage::VolumeInfo& info, const RenderOptions& o)
{
    VolumeGeometry g{info.dims, o.spacing.value_or(info.spacing), o.origin.value_or(info.origin)};
    for (int a = 0; a < 3; ++a) {
        const double s = g.spacing[std::size_t(a)];
        if (!(s > 0) || !std::isfinite(s)) throw InputError(info.name + ": spacing must be positive and finite");
        if (!std::isfinite(g.origin[std::size_t(a)])) throw InputError(info.name + ": origin must be finite");
        if (g.dims[std::size_t(a)] < 1) throw InputError(info.name + ": empty volume");
    }
    return g;
}

namespace {

void validateCamera(const CameraOptions& c)
{
    if (c.width < 1 || c.height < 1) throw InputError("--width and --height must be at least 1");
    if (c.width > 32768 || c.height > 32768) throw InputError("--width and --height must be at most 32768");
}

} // namespace

void validateFrameOptions(const RenderOptions& o, const VolumeGeometry& g)
{
    validateCamera(o.camera);
    Camera(g.bounds(), o.camera); // refuses contradictory cameras before any work
    if (!(o.step > 0) || !std::isfinite(o.step)) throw InputError("--step must be a positive number");
    if (o.opacityUnit && (!(*o.opacityUnit > 0) || !std::isfinite(*o.opacityUnit)))
        throw InputError("--opacity-unit must be a positive number");
}

namespace {

void validate(const RenderOptions& o, const VolumeGeometry& g, double dt)
{
    validateFrameOptions(o, g);
    if (!(o.ert > 0 && o.ert <= 1)) throw InputError("--ert must be in (0, 1]");
    if (o.brickSize < 1 || o.brickSize > 4096) throw InputError("--brick must be in [1, 4096]");
    // Every frame plans one task per brick: bound them before planning allocates.
    double bricks = 1;
    for (std::size_t a = 0; a < 3; ++a) bricks *= std::max(1.0, std::ceil(double(g.dims[a] - 1) / double(o.brickSize)));
    if (bricks > double(1 << 22))
        throw InputError("--brick " + std::to_string(o.brickSize) + " cuts this volume into " + std::to_string(std::int64_t(bricks)) +
                         " bricks; at most 4194304 (use a larger --brick)");
    if (!(o.maxSamples >= 0)) throw InputError("--max-samples must be a positive number");
    // Every ray of the first frame may cross the whole volume: the frame's own plan bounds it
    // more closely (frameSampleBound), this only the samples a ray may take.
    checkSamples(o, sampleWork(g, "--step " + numberText(o.step), dt, 0, o.camera.width, o.camera.height));
}

/// Samples the plan's frame takes at most: every pixel of a brick's footprint samples the
/// whole of the brick's diagonal (and one more sample where a ray enters it).
double frameSampleBound(const FramePlan& plan, const VolumeGeometry& g, double dt)
{
    double samples = 0;
    for (const BrickTask& t : plan.bricks) {
        double d2 = 0;
        for (std::size_t a = 0; a < 3; ++a) {
            const double e = double(t.hi[a] - t.lo[a]) * g.spacing[a];
            d2 += e * e;
        }
        samples += double(t.footprintPixels()) * (std::sqrt(d2) / dt + 1);
    }
    return samples;
}

/// A figure a message explains with: whole numbers up to a million as they are, others to
/// three digits ("5.2e+07", "52.2").
std::string figureText(double v)
{
    char buf[32];
    std::snprintf(buf, sizeof buf, v < 1e6 && v == std::floor(v) ? "%.0f" : "%.3g", v);
    return buf;
}

// ---- ranks (MPI): brick assignment, fault-test hook, per-rank stats ----

/// Owner rank of each brick of plan.bricks (same on every rank: the plan is deterministic).
std::vector<int> assignBricks(const FramePlan& plan, int ranks, RenderOptions::BrickAssign how)
{
    const std::size_t n = plan.bricks.size();
    std::vector<int> owner(n, 0);
    if (ranks <= 1) return owner;
    if (how == RenderOptions::BrickAssign::RoundRobin) {
        for (std::size_t i = 0; i < n; ++i) owner[i] = int(i % std::size_t(ranks));
        return owner;
    }
    // k-d split: cut the bricks' grid coordinates along the widest axis so that each side
    // gets bricks in proportion to its ranks; recurse. Every brick weighs one (the plan holds
    // only visible bricks not known empty).
    const storage::Index3 g = plan.grid;
    std::vector<std::array<std::int64_t, 3>> at(n);
    for (std::size_t i = 0; i < n; ++i) {
        const std::int64_t id = plan.bricks[i].id;
        at[i] = {id % g[0], (id / g[0]) % g[1], id / (g[0] * g[1])};
    }
    std::vector<std::size_t> idx(n);
    std::iota(idx.begin(), idx.end(), std::size_t(0));
    const auto split = [&](auto& self, std::size_t b, std::size_t e, int r0, int nr) -> void {
        if (nr == 1 || e - b == 0) {
            for (std::size_t i = b; i < e; ++i) owner[idx[i]] = r0;
            return;
        }
        int axis = 0;
        std::int64_t widest = -1;
        for (int a = 0; a < 3; ++a) {
            std::int64_t lo = INT64_MAX, hi = INT64_MIN;
            for (std::size_t i = b; i < e; ++i) lo = std::min(lo, at[idx[i]][std::size_t(a)]), hi = std::max(hi, at[idx[i]][std::size_t(a)]);
            if (hi - lo > widest) widest = hi - lo, axis = a;
        }
        std::sort(idx.begin() + std::ptrdiff_t(b), idx.begin() + std::ptrdiff_t(e), [&](std::size_t x, std::size_t y) {
            const auto ax = at[x][std::size_t(axis)], ay = at[y][std::size_t(axis)];
            return ax != ay ? ax < ay : plan.bricks[x].id < plan.bricks[y].id;
        });
        const int left = nr / 2;
        const std::size_t cut = b + ((e - b) * std::size_t(left) + std::size_t(nr) / 2) / std::size_t(nr);
        self(self, b, cut, r0, left);
        self(self, cut, e, r0 + left, nr - left);
    };
    split(split, 0, n, 0, ranks);
    return owner;
}

/// A technique's MapReduce jobs, one per backend, made for the frame size and kept across frames.
template <class Tech>
struct TechniqueJobs {
    using Reducer = TechniqueReducer<Tech>;
    using CpuJob = pipeline::MapReduce<BrickSource, CpuMapper<Tech>, Reducer>;
    using GpuJob = pipeline::MapReduce<GpuBrickSource, GpuMapper<typename Tech::Fragment>, Reducer>;
    Tech tech;
    std::unique_ptr<CpuJob> cpu;
    std::unique_ptr<GpuJob> gpu;
};
template <class V>
struct JobsOf;
template <class... T>
struct JobsOf<std::variant<T...>> {
    using type = std::variant<TechniqueJobs<T>...>;
};
using Jobs = typename JobsOf<Technique>::type;

Jobs jobsFor(const Technique& technique)
{
    return std::visit([](const auto& t) -> Jobs { return TechniqueJobs<std::decay_t<decltype(t)>>{t, nullptr, nullptr}; }, technique);
}

/// Whether the technique's CPU mapper counts the opacity in front of a brick (--ert-scope ray).
bool castsWholeRays(const Technique& technique)
{
    return std::visit([](const auto& t) { return CpuMapper<std::decay_t<decltype(t)>>::kRayScopeErt; }, technique);
}

/// The spans of one frame, for its stats: recorded since the frame began, whoever else is
/// recording (profile --trace keeps its own). Spans recorded only for the stats are dropped
/// with the frame, so frames do not pile them up.
class FrameSpans {
public:
    explicit FrameSpans(bool record) : m_before(trace::enabled()), m_record(record)
    {
        if (m_before != m_record) trace::setEnabled(m_record);
        m_mark = trace::mark();
    }
    ~FrameSpans()
    {
        if (m_before != m_record) trace::setEnabled(m_before);
        if (!m_before) trace::truncate(m_mark);
    }
    FrameSpans(const FrameSpans&) = delete;
    FrameSpans& operator=(const FrameSpans&) = delete;
    std::vector<trace::StageSummary> summary() const { return trace::summarizeSince(m_mark); }

private:
    bool m_before, m_record;
    trace::Mark m_mark;
};

} // namespace

struct Renderer::State {
    const storage::VolumeSource& volume;
    RenderOptions options;
    pipeline::Transport& transport;
    VolumeGeometry geometry;
    TechniqueTraits traits;
    double dt = 0, unit = 1;
    std::pair<double, double> range;
    std::unique_ptr<TransferTable> table;
    std::unique_ptr<PreintegratedTable> preint; ///< --preintegrate
    int apron = 0;      ///< extra voxels around each brick's box: pre-integrated segment ends (ceil(step / 2) + 1), the technique's
    int levelApron = 0; ///< coarser levels: extra voxels of the level (the technique's gradient probes)
    float skipMargin = 0; ///< value margin of the transparency tests (one pre-integration table cell)
    float valueScale = 1; ///< power of two applied to voxels on load (and to the table's range)
    std::vector<std::vector<BrickRange>> brickRanges; ///< [level][brick]
    std::vector<const storage::VolumeSource*> levels;  ///< level of detail k
    BrickCache brickCache;
    std::unique_ptr<pipeline::KeyPartition> partition;
    Jobs jobs;
    std::vector<hd::RaySetup<float>> rays; ///< per pixel, recomputed each frame
    std::vector<std::atomic<float>> opaqueU; ///< per pixel, reset each frame (FrameContext::opaqueU)
    std::vector<std::atomic<std::uint64_t>> frontT; ///< per pixel, reset each frame (FrameContext::frontT)

    // ---- CUDA backend ----
    bool useCuda = false;
    bool reduceOnGpu = false;
    int device = 0;
    std::unique_ptr<gpu::Caster> caster; ///< made with the renderer (useCuda)
    std::vector<unsigned char> residentFlags;
    ImageRGBA spareImage; ///< Renderer::recycle

    State(const storage::VolumeSource& v, const RenderOptions& o, pipeline::Transport& t)
        : volume(v), options(o), transport(t), geometry(volumeGeometry(v.info(), o)), traits(traitsOf(o.technique))
    {
        dt = o.step * geometry.minSpacing();
        validate(o, geometry, dt);
        validateTechnique(o.technique);
        checkFrameSamples(planFrame(geometry, o.brickSize, Camera(geometry.bounds(), o.camera)), o.camera.width, o.camera.height);
        if (o.frameMemoryBytes) checkFrameMemory(o, o.camera.width, o.camera.height, o.frameMemoryBytes); // (before the value range reads the volume)
        unit = o.opacityUnit.value_or(geometry.defaultOpacityUnit());
        range = transferRange(v, o);
        const TransferFunction tf =
            (o.transferFunction.colors.empty() ? loadTransferFunction("cool-warm") : o.transferFunction).overRange(range.first, range.second);
        // Values whose span is far from 1 (f32 data near +-FLT_MAX, or spanning 1e-37) would
        // overflow float arithmetic: differences of neighbouring voxels, the table position
        // (v - lo) * scale. Bricks are then scaled by a power of two on load (exact), and the
        // table with them.
        const double span = range.second - range.first;
        if (std::isfinite(span) && (span > 0x1p40 || span < 0x1p-40))
            valueScale = float(std::ldexp(1.0, -std::ilogb(span)));
        else if (!std::isfinite(span))
            valueScale = 0x1p-64f;
        table = std::make_unique<TransferTable>(tf, range.first * valueScale, range.second * valueScale, dt / unit);
        scaleTechniqueValues(options.technique, valueScale);
        jobs = jobsFor(options.technique);
        if (o.preintegrate) {
            if (!traits.preintegrates)
                throw InputError(std::string("--preintegrate applies to --mode ") +
                                 techniqueNamesWhere([](const TechniqueTraits& tt) { return tt.preintegrates; }) + ", not with " +
                                 techniqueOption(o.technique));
            preint = std::make_unique<PreintegratedTable>(*table, dt / unit);
            // A segment's ends lie up to dt / 2 from its owned midpoint: at most step / 2 voxels
            // on any axis (dt is a multiple of the smallest spacing); one more for trilinear.
            apron = int(std::ceil(o.step / 2)) + 1;
            // The table is bilinear over its nodes: a value range is transparent only when the
            // node cells around it are.
            skipMargin = float(1.0 / double(preint->view().scale));
        }
        // Samples or gradient probes the technique reads outside a brick's box: its apron, and
        // for a coarser level two voxels of that level (gradient probes one level voxel away).
        if (const int a = apronVoxels(options.technique, o.step); a > 0) {
            apron = std::max(apron, a);
            levelApron = 2;
        }
        if (o.ertPerRay && !castsWholeRays(o.technique))
            throw InputError("--ert-scope ray is not available with " + techniqueOption(o.technique));
        if (o.packetLanes != 0 && o.packetLanes != 8 && o.packetLanes != 16) throw InputError("--packet-lanes must be 8 or 16");
        if (o.packetLanes > widestPacketLanes())
            throw InputError("--packet-lanes " + std::to_string(o.packetLanes) + ": this CPU runs at most " +
                             std::to_string(widestPacketLanes()));
        levels.push_back(&v);
        if (o.store)
            for (std::size_t k = 1; k < o.store->levels.size(); ++k) levels.push_back(o.store->levels[k].get());
        if (o.lod >= int(levels.size()))
            throw InputError("--lod " + std::to_string(o.lod) + ": the input has levels 0.." + std::to_string(levels.size() - 1));
        if (!(o.lodPixels > 0) || !std::isfinite(o.lodPixels)) throw InputError("--lod-pixels must be a positive number");
        if (o.batchBytes < 64 || o.batchBytes > (std::size_t(1) << 30)) throw InputError("--batch must be in [64, 1G] bytes");
        chooseBackend();
        if (useCuda && options.brickAuto) {
            const int chunk = options.store ? options.store->chunk : 0;
            options.brickSize = chunk > 0 ? chunk * std::max(1, (128 + chunk / 2) / chunk) : 128;
            validate(options, geometry, dt);
        }
        // The CUDA context, streams and the atlas are set up here, not in the first frame:
        // that frame then times what it streams (profile reports this as setup_ms).
        if (useCuda) {
            const storage::Index3 grid = brickGrid(geometry, options.brickSize); // (validated: at most 4M bricks)
            makeCaster(grid[0] * grid[1] * grid[2]);
        }
        prepareFrames(options.camera.width, options.camera.height);
    }

    /// What depends on the frame size alone, made here for the renderer's own size
    /// (options.camera, validated above) as the caster makes its buffers, and again for a frame
    /// of another size: the pixel partition, the backend's MapReduce job (its slots and
    /// per-pixel counts; jobs keep a reference to the partition) and the image.
    void prepareFrames(int W, int H)
    {
        if (options.frameMemoryBytes) checkFrameMemory(options, W, H, options.frameMemoryBytes);
        partition = std::make_unique<pipeline::KeyPartition>(std::uint32_t(W), std::uint32_t(H), transport.size(), options.partition);
        spareImage = ImageRGBA(W, H);
        std::visit(
            [&](auto& j) {
                j.cpu.reset();
                j.gpu.reset();
                if (useCuda) j.gpu = std::make_unique<typename std::decay_t<decltype(j)>::GpuJob>(config(), *partition, transport);
                else j.cpu = std::make_unique<typename std::decay_t<decltype(j)>::CpuJob>(config(), *partition, transport);
            },
            jobs);
    }

    /// --backend: auto takes CUDA when this build has it and a device is visible; asking for
    /// CUDA where there is none is an error, never a silent fallback.
    void chooseBackend()
    {
        using B = RenderOptions::Backend;
        if (options.streams < 1 || options.streams > 64) throw InputError("--streams must be in [1, 64]");
        std::string why;
        if (options.backend == B::Cpu) {
            if (options.reduceOn == RenderOptions::ReduceOn::Gpu) throw InputError("--reduce-on gpu needs --backend cuda");
            return;
        }
        if (!gpu::builtWithCuda()) {
            if (options.backend == B::Cuda) throw InputError("--backend cuda: this voxstream was built without CUDA (VOXSTREAM_CUDA=OFF)");
            return;
        }
        const std::vector<gpu::DeviceInfo> devices = gpu::cudaDevices(&why);
        if (devices.empty()) {
            if (options.backend == B::Cuda) throw InputError("--backend cuda: no usable CUDA device (" + why + ")");
            return;
        }
        if (options.reference) return; // the reference is a CPU path by definition
        if (options.ertPerRay) {
            if (options.backend == B::Cuda) throw InputError("--ert-scope ray and --backend cuda exclude each other (CUDA terminates per fragment)");
            return; // auto: the backend that has it
        }
        useCuda = true;
        // Under mpirun each rank takes the GPU of its local rank index.
        const int local = pipeline::detectLauncher().localRank;
        device = options.gpuDevice >= 0 ? options.gpuDevice : local % int(devices.size());
        if (device >= int(devices.size()))
            throw InputError("--device " + std::to_string(device) + ": " + std::to_string(devices.size()) + " CUDA device(s) visible");
        using R = RenderOptions::ReduceOn;
        if (options.reduceOn == R::Gpu && transport.size() > 1)
            throw InputError("--reduce-on gpu composites one rank's fragments on its GPU: use --reduce-on cpu with several ranks");
        // Compositing on the device wins at every fragment count of one frame measured
        // (tools/bench/gpu), so auto takes it whenever fragments need not travel.
        reduceOnGpu = options.reduceOn == R::Gpu || (options.reduceOn == R::Auto && transport.size() == 1);
    }

    void makeCaster(std::int64_t bricksTotal)
    {
        gpu::CasterConfig c;
        c.device = device;
        c.streams = options.streams;
        c.memoryBytes = options.gpuMemoryBytes;
        c.reduceOnGpu = reduceOnGpu;
        c.expectedBricks = bricksTotal;
        c.batchSlots = int(config().slots);
        c.frameWidth = options.camera.width;
        c.frameHeight = options.camera.height;
        // Level 0 holds brickSize + 1 voxels per axis (plus the pre-integration apron); a
        // coarser level at most half of it plus rounding and its own one-voxel apron.
        const int b = options.brickSize, most = std::max(b + 1 + 2 * apron, (b + 1) / 2 + 4 + apron + 2 * levelApron);
        for (int a = 0; a < 3; ++a) c.maxBrickDims[a] = int(std::min<std::int64_t>(most, geometry.dims[std::size_t(a)]));
        caster = gpu::makeCudaCaster(c);
    }

    /// The frame's bricks: visible ones in front-to-back order, at their level of detail, those
    /// empty by the store's statistics left out, and (several ranks) only this rank's.
    FramePlan planBricks(const Camera& camera, RenderStats& stats) const
    {
        FramePlan plan;
        {
            trace::ScopedSpan span("plan");
            plan = planFrame(geometry, options.brickSize, camera);
        }
        checkFrameSamples(plan, camera.width(), camera.height()); // the whole frame's (every rank refuses alike)
        stats.brickSize = options.brickSize;
        stats.bricksTotal = plan.bricksTotal;
        stats.bricksOutsideView = plan.bricksOutsideView;
        if (apron > 0) // level-0 bricks hold what their samples read outside the box (assignLevels widens the others)
            for (BrickTask& t : plan.bricks)
                for (std::size_t a = 0; a < 3; ++a) {
                    const std::int64_t lo = std::max<std::int64_t>(0, t.lo[a] - apron);
                    const std::int64_t hi = std::min<std::int64_t>(geometry.dims[a] - 1, t.hi[a] + apron);
                    t.dataLo[a] = lo;
                    t.dataCount[a] = hi - lo + 1;
                }
        assignLevels(plan, camera, stats);
        if (transport.size() > 1) { // this rank maps only its bricks (same plan on every rank)
            const std::vector<int> owner = assignBricks(plan, transport.size(), options.assign);
            std::vector<BrickTask> mine;
            for (std::size_t i = 0; i < plan.bricks.size(); ++i)
                if (owner[i] == transport.rank()) mine.push_back(plan.bricks[i]);
            plan.bricks = std::move(mine);
        }
        stats.bricksPerLevel.assign(levels.size(), 0);
        for (const BrickTask& t : plan.bricks) ++stats.bricksPerLevel[std::size_t(t.level)];
        stats.bricksRead = std::int64_t(plan.bricks.size());
        return plan;
    }

    void checkFrameSamples(const FramePlan& plan, int width, int height) const
    {
        checkSamples(options, sampleWork(geometry, "--step " + numberText(options.step), dt, frameSampleBound(plan, geometry, dt), width, height));
    }

    /// Level of detail for each brick, its data box at that level, and skipping by the
    /// store's statistics (bricks whose values show nothing are never read).
    void assignLevels(FramePlan& plan, const Camera& camera, RenderStats& stats) const
    {
        const storage::OpenedStore* store = options.store;
        // Statistics cover whole chunks (and their high-side apron): usable for bricks of whole chunks.
        const bool statsUsable = store && options.brickSize % store->chunk == 0 && options.skipEmpty;
        const double s0 = geometry.minSpacing();
        std::vector<BrickTask> kept;
        kept.reserve(plan.bricks.size());
        for (BrickTask t : plan.bricks) {
            int k = 0;
            if (options.lod >= 0) {
                k = options.lod;
            } else if (levels.size() > 1) {
                const double pixel = camera.parallel() ? camera.pixelSize() : std::max(t.nearT, 0.0) * camera.pixelSize();
                while (k + 1 < int(levels.size()) && std::ldexp(s0, k + 1) <= options.lodPixels * pixel) ++k;
            }
            if (k > 0) {
                const storage::Index3& n = levels[std::size_t(k)]->info().dims;
                const double f = std::ldexp(1.0, -k), off = -0.5 * (1.0 - f);
                for (std::size_t a = 0; a < 3; ++a) {
                    const std::int64_t d0 =
                        std::max<std::int64_t>(0, std::int64_t(std::floor(double(t.lo[a] - apron) * f + off)) - levelApron);
                    const std::int64_t d1 =
                        std::min<std::int64_t>(n[a] - 1, std::int64_t(std::ceil(double(t.hi[a] + apron) * f + off)) + 1 + levelApron);
                    t.dataLo[a] = std::min(d0, n[a] - 1);
                    t.dataCount[a] = std::max<std::int64_t>(1, d1 - t.dataLo[a] + 1);
                    t.levelDims[a] = n[a];
                }
            }
            t.level = k;
            if (statsUsable && isEmptyByStats(t)) {
                ++stats.bricksSkippedByStats;
                continue;
            }
            kept.push_back(t);
        }
        plan.bricks = std::move(kept);
    }

    /// Leaves out of the plan the bricks an earlier frame read and found to show nothing: they
    /// are neither cached nor uploaded, so each frame would read them again. Counted as empty.
    void dropKnownEmpty(FramePlan& plan, RenderStats& stats) const
    {
        const std::size_t before = plan.bricks.size();
        std::erase_if(plan.bricks, [&](const BrickTask& t) {
            const BrickRange& r = brickRanges[std::size_t(t.level)][std::size_t(t.id)];
            if (r.known) return !r.anyFinite || (options.skipEmpty && !shows(r.lo, r.hi));
            // A brick inside chunks never written holds the fill value: known without reading it.
            const std::optional<float> v = storage::uniformValue(*levels[std::size_t(t.level)], t.dataLo, t.dataCount);
            if (!v) return false;
            const float scaled = *v * valueScale;
            return !std::isfinite(scaled) || (options.skipEmpty && !shows(scaled, scaled));
        });
        const auto dropped = std::int64_t(before - plan.bricks.size());
        stats.bricksRead -= dropped;
        stats.bricksKnownEmpty = dropped;
    }

    /// Whether values in [lo, hi] (scaled) can show under the technique and transfer function.
    bool shows(float lo, float hi) const
    {
        return std::visit(
            [&](const auto& tech) {
                return techniqueShows(tech, lo, hi, [&](float a, float b) { return table->anyAlpha(a - skipMargin, b + skipMargin); });
            },
            options.technique);
    }

    bool isEmptyByStats(const BrickTask& t) const
    {
        const storage::OpenedStore& store = *options.store;
        const std::vector<float>& st = store.stats[std::size_t(t.level)];
        const storage::Index3& grid = store.chunkGrid[std::size_t(t.level)];
        const std::int64_t C = store.chunk;
        std::int64_t c0[3], c1[3];
        for (std::size_t a = 0; a < 3; ++a) {
            const std::int64_t d0 = t.dataLo[a], d1 = t.dataLo[a] + t.dataCount[a] - 1;
            // A chunk's range includes its high-side apron, so the last voxel may come from it.
            c0[a] = std::min(d0 / C, grid[a] - 1);
            c1[a] = std::min(std::max(d0, d1 - 1) / C, grid[a] - 1);
        }
        for (std::int64_t z = c0[2]; z <= c1[2]; ++z)
            for (std::int64_t y = c0[1]; y <= c1[1]; ++y)
                for (std::int64_t x = c0[0]; x <= c1[0]; ++x) {
                    const std::size_t i = std::size_t((z * grid[1] + y) * grid[0] + x) * 2;
                    if (st[i] <= st[i + 1] && shows(st[i] * valueScale, st[i + 1] * valueScale)) return false;
                }
        return true;
    }

    /// The frame's constants, and on the CPU its ray table and per-pixel stop state.
    FrameContext frameContext(const FramePlan& plan, const Camera& camera, int W, int H)
    {
        FrameContext ctx;
        const hd::VolumeFrame<double> vf = geometry.frame();
        ctx.volume = {hd::Vec3f::from(vf.origin), hd::Vec3f::from(vf.invSpacing), hd::Vec3f::from(vf.extent)};
        ctx.grid = {float(dt), float(dt)};
        ctx.jitter = options.jitter;
        if (preint) ctx.preint = preint->view();
        ctx.tf = table->view();
        ctx.invUnit = float(1.0 / unit);
        ctx.stopT = float(1.0 - options.ert);
        ctx.width = W;
        ctx.height = H;
        ctx.macroCell = kMacroCell;
        ctx.table = table.get();
        ctx.skipMargin = skipMargin;
        ctx.skipEmpty = options.skipEmpty;
        ctx.packets = options.packets;
        ctx.packetLanes = options.packetLanes ? options.packetLanes : widestPacketLanes();
        ctx.camera = &camera;
        ctx.geometry = &geometry;
        ctx.light = hd::Vec3f::from(camera.direction() * -1.0); // the headlight
        if (useCuda) return ctx; // (the CUDA backend makes its ray table and stop state on the device)
        {
            // Every brick a ray crosses needs the same entry point and length: compute them once,
            // for the pixels of the bricks' footprints only (nothing reads the others' rays; a
            // volume seen whole covers less than half of the image).
            trace::ScopedSpan span("rays");
            rays.resize(std::size_t(W) * std::size_t(H));
            int x0 = W, x1 = 0, y0 = H, y1 = 0;
            for (const BrickTask& t : plan.bricks)
                x0 = std::min(x0, t.px0), x1 = std::max(x1, t.px1), y0 = std::min(y0, t.py0), y1 = std::max(y1, t.py1);
            const hd::RayGen<float> gen = camera.rayGen<float>();
            tbb::parallel_for(y0, std::max(y0, y1), [&](int y) {
                setupRayRow(gen, ctx.volume, y, x0, x1, rays.data() + std::size_t(y) * std::size_t(W));
            });
            ctx.rays = rays.data();
        }
        if (traits.terminates) {
            if (opaqueU.size() != std::size_t(W) * std::size_t(H)) opaqueU = std::vector<std::atomic<float>>(std::size_t(W) * std::size_t(H));
            for (auto& o : opaqueU) o.store(std::numeric_limits<float>::infinity(), std::memory_order_relaxed);
            ctx.opaqueU = opaqueU.data();
            if (options.ertPerRay && options.ert < 1) {
                if (frontT.size() != opaqueU.size()) frontT = std::vector<std::atomic<std::uint64_t>>(opaqueU.size());
                for (auto& f : frontT) f.store(kFrontNone, std::memory_order_relaxed);
                ctx.frontT = frontT.data();
            }
        }
        return ctx;
    }

    /// What a frame's casting reads and writes besides the technique's jobs.
    struct Frame {
        const FramePlan& plan;
        const Camera& camera;
        const FrameContext& ctx;
        BrickSource& source;
        MapperCounters& counters;
        float* pixels; ///< rank 0: width * height premultiplied RGBA, every pixel written; else nullptr
        RenderStats& stats;
    };

    template <class Tech>
    void castOnCpu(TechniqueJobs<Tech>& tj, Frame& f)
    {
        if (Tech::kTerminates && options.skipEmpty) f.source.setOcclusion(&f.ctx);
        CpuMapper<Tech> mapper(tj.tech, f.ctx, f.counters);
        f.stats.mapReduce = runFrame(tj.cpu, f.source, mapper, TechniqueReducer<Tech>{tj.tech},
                                     TechniqueStitch<Tech>{tj.tech, f.ctx.tf, f.pixels});
    }

    template <class Tech>
    void castOnGpu(TechniqueJobs<Tech>& tj, Frame& f)
    {
        RenderStats& stats = f.stats;
        stats.backend = "cuda";
        stats.device = caster->describe();
        gpu::FrameSetup frame;
        frame.params = f.ctx;
        frame.rays = f.camera.rayGen<float>();
        frame.technique = int(options.technique.index());
        frame.techniqueState = &tj.tech;
        for (const BrickTask& t : f.plan.bricks) frame.fragmentBound += std::uint64_t(t.footprintPixels()) * Tech::kMaxFragments;
        const bool cull = Tech::kTerminates && options.skipEmpty; // as the CPU's occlusion
        frame.occlusionSnapshots = cull;
        const TechniqueReducer<Tech> reducer{tj.tech};
        const int W = f.ctx.width, H = f.ctx.height;
        std::int64_t occluded = 0;
        // Reduce on the device: a frame whose fragments overflow the buffer is cast again into
        // the grown buffer (only ever the first frames).
        for (int attempt = 0;; ++attempt) {
            {
                trace::ScopedSpan span("rays");
                caster->beginFrame(frame);
            }
            f.counters.bricksCast = 0;
            f.counters.bricksEmpty = 0;
            residentFlags.assign(f.plan.bricks.size(), 0);
            GpuBrickSource gpuSource(f.source, f.plan.bricks, brickRanges, *caster, f.ctx, options.technique, f.plan.bricksTotal,
                                     residentFlags, f.counters, options.readAheadBricks);
            gpuSource.setOcclusion(cull);
            GpuMapper<typename Tech::Fragment> mapper(*caster, f.plan.bricks, reduceOnGpu, Tech::kMaxFragments);
            bool complete = true;
            if (reduceOnGpu) {
                stats.mapReduce = runFrame(tj.gpu, gpuSource, mapper, reducer, nullptr);
                const gpu::Caster::Reduced reduced = caster->finishFrame();
                complete = reduced.complete;
                if (complete && f.pixels) {
                    trace::ScopedSpan span("stitch");
                    if constexpr (hd::FoldsOnDevice<Tech>::value) {
                        const Tech& tech = tj.tech;
                        tbb::parallel_for(std::size_t(0), std::size_t(W) * std::size_t(H), [&](std::size_t k) {
                            tech.stitch(tech.unfold(reduced.folded[k]), f.ctx.tf, f.pixels + 4 * k);
                        });
                    } else {
                        const std::size_t n = std::size_t(W) * std::size_t(H) * 4;
                        tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, 1 << 16), [&](const tbb::blocked_range<std::size_t>& r) {
                            std::memcpy(f.pixels + r.begin(), reduced.rgba + r.begin(), (r.end() - r.begin()) * sizeof(float));
                        });
                    }
                }
            } else {
                stats.mapReduce = runFrame(tj.gpu, gpuSource, mapper, reducer, TechniqueStitch<Tech>{tj.tech, f.ctx.tf, f.pixels});
            }
            occluded = gpuSource.occludedBricks();
            if (complete) break;
            VX_CHECK(attempt == 0); // the buffer grew to what the frame needs
        }
        stats.bricksRead -= occluded;
        stats.bricksOccluded = occluded;
        const gpu::CasterCounters gc = caster->counters();
        stats.bricksResident = gc.bricksResident;
        stats.bricksUploaded = gc.bricksUploaded;
        stats.bytesUploaded = gc.bytesUploaded;
        stats.bricksRead -= std::int64_t(std::count(residentFlags.begin(), residentFlags.end(), 1));
        f.counters.samples = gc.samples;
        if (reduceOnGpu) stats.mapReduce.valuesEmitted = std::size_t(gc.fragments);
    }

    pipeline::MapReduceConfig config() const
    {
        pipeline::MapReduceConfig cfg;
        cfg.slots = bricksInFlight(options, useCuda);
        // Every slot may be loading at once: chunk reads are preads (HDF5 stores whose chunk
        // index voxstream reads, raw, NumPy, NRRD), decoding runs on every core, and where
        // HDF5 itself reads the chunks its lock serializes them inside anyway; loads limited
        // to two at a time kept half the cores of a first frame idle.
        cfg.loadConcurrency = 0;
        cfg.batchBytes = options.batchBytes;
        return cfg;
    }

    /// One MapReduce of the frame; the results stitched into the image (rank 0 gathers every
    /// rank's pixels) unless stitch is nullptr (a GPU composited the image).
    template <class Job, class Source, class Mapper, class Reducer, class Stitch>
    pipeline::MapReduceStats runFrame(std::unique_ptr<Job>& job, Source& source, Mapper& mapper, const Reducer& reducer, Stitch&& stitch)
    {
        VX_CHECK(job != nullptr); // (prepareFrames made it for the frame size)
        const auto& out = job->run(source, mapper, reducer);
        if constexpr (std::is_null_pointer_v<std::decay_t<Stitch>>) {
            return out.stats;
        } else {
            trace::ScopedSpan span("stitch");
            const auto stitchAll = [&](int rank, const typename Reducer::Result* results, std::size_t n) {
                tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, 4096), [&](const tbb::blocked_range<std::size_t>& r) {
                    for (std::size_t i = r.begin(); i != r.end(); ++i) stitch(partition->keyAt(rank, std::uint32_t(i)), results[i]);
                });
            };
            if (transport.size() == 1) { // the only rank owns every pixel: no gather, no copy
                stitchAll(0, out.results.data(), out.results.size());
                return out.stats;
            }
            const auto parts = transport.gather(std::as_bytes(std::span(out.results)));
            for (std::size_t rank = 0; rank < parts.size(); ++rank) {
                const std::size_t n = parts[rank].size() / sizeof(typename Reducer::Result);
                VX_CHECK(n == partition->ownedCount(int(rank)));
                std::vector<typename Reducer::Result> results(n);
                std::memcpy(static_cast<void*>(results.data()), parts[rank].data(), parts[rank].size());
                stitchAll(int(rank), results.data(), n);
            }
            return out.stats;
        }
    }

    /// The frame's image: the spare one when it has the size (every pixel is overwritten).
    ImageRGBA frameImage(int W, int H)
    {
        if (spareImage.width != W || spareImage.height != H) {
            spareImage = {};
            return ImageRGBA(W, H);
        }
        ImageRGBA image = std::move(spareImage);
        spareImage = {};
        return image;
    }

    /// Fails the way options.testFault says, on its rank (the source's beforeLoad).
    void injectFault(BrickSource& source) const
    {
        using K = RenderOptions::TestFault::Kind;
        const RenderOptions::TestFault fault = options.testFault;
        if (fault.kind == K::None || fault.rank != transport.rank()) return;
        source.setBeforeLoad([fault](const BrickTask& t) {
            if (fault.kind == K::Kill) std::raise(SIGKILL);
            while (fault.kind == K::Hang) std::this_thread::sleep_for(std::chrono::seconds(1));
            throw Error("test fault: rank " + std::to_string(fault.rank) + " failed on brick " + std::to_string(t.id));
        });
    }
};

Renderer::Renderer(const storage::VolumeSource& volume, const RenderOptions& options, pipeline::Transport& transport)
    : m(std::make_unique<State>(volume, options, transport))
{
}

Renderer::~Renderer() = default;

void Renderer::recycle(ImageRGBA&& image)
{
    if (image.rgba.size() == std::size_t(image.width) * std::size_t(image.height) * 4) m->spareImage = std::move(image);
}

RenderResult Renderer::render(const CameraOptions& cameraOptions)
{
    validateCamera(cameraOptions);
    const std::uint64_t t0 = trace::nowNs();
    const FrameSpans spans(m->options.recordSpans);
    RenderResult result;
    RenderStats& stats = result.stats;
    stats.valueRange = m->range;

    const Camera camera(m->geometry.bounds(), cameraOptions);
    FramePlan plan = m->planBricks(camera, stats);
    if (m->brickRanges.size() != m->levels.size() || m->brickRanges[0].size() != std::size_t(plan.bricksTotal))
        m->brickRanges.assign(m->levels.size(), std::vector<BrickRange>(std::size_t(plan.bricksTotal)));
    m->dropKnownEmpty(plan, stats);
    std::vector<storage::VolumeSource::IoCounters> ioBefore;
    for (const auto* level : m->levels) ioBefore.push_back(level->ioCounters());
    const int W = cameraOptions.width, H = cameraOptions.height;
    if (m->partition->width() != std::uint32_t(W) || m->partition->height() != std::uint32_t(H)) m->prepareFrames(W, H);
    const FrameContext ctx = m->frameContext(plan, camera, W, H);

    m->brickCache.configure(m->levels.size(), std::size_t(plan.bricksTotal), m->options.brickCacheBytes);
    BrickSource source(m->levels, plan.bricks, m->brickRanges, m->brickCache);
    source.setValueScale(m->valueScale);
    m->injectFault(source);
    std::unique_ptr<storage::ProgressBar> progress;
    if (m->options.progress && m->transport.rank() == 0) {
        std::uint64_t voxelBytes = 0;
        for (const BrickTask& t : plan.bricks) voxelBytes += std::uint64_t(t.dataCount[0] * t.dataCount[1] * t.dataCount[2]) * 4;
        if (voxelBytes > (std::uint64_t(256) << 20)) {
            progress = std::make_unique<storage::ProgressBar>("render", voxelBytes, true);
            source.setProgress(progress.get());
        }
    }
    MapperCounters counters;
    if (m->transport.rank() == 0) result.image = m->frameImage(W, H); // (rank 0 stitches every pixel)
    State::Frame frame{plan, camera, ctx, source, counters, result.image.rgba.empty() ? nullptr : result.image.rgba.data(), stats};
    std::visit([&](auto& jobs) { m->useCuda ? m->castOnGpu(jobs, frame) : m->castOnCpu(jobs, frame); }, m->jobs);
    if (progress) progress->finish();

    stats.bricksCast = counters.bricksCast.load();
    stats.bricksOccluded += source.occludedBricks();
    stats.bricksFromCache = source.cachedBricks();
    stats.brickCacheBytes = m->brickCache.bytes();
    stats.bricksRead -= source.occludedBricks();
    stats.bricksEmpty = counters.bricksEmpty.load() + stats.bricksKnownEmpty;
    for (std::size_t k = 0; k < m->levels.size(); ++k) {
        const auto now = m->levels[k]->ioCounters();
        stats.io.bytesRead += now.bytesRead - ioBefore[k].bytesRead;
        stats.io.bytesDecoded += now.bytesDecoded - ioBefore[k].bytesDecoded;
        stats.io.cacheHits += now.cacheHits - ioBefore[k].cacheHits;
        stats.io.cacheMisses += now.cacheMisses - ioBefore[k].cacheMisses;
    }
    stats.samples = counters.samples.load();
    stats.nonFiniteVoxels = source.nonFiniteVoxels();
    stats.fragments = std::int64_t(stats.mapReduce.valuesEmitted);
    stats.bytesAssembled = source.bytesRead();
    stats.wallMs = double(trace::nowNs() - t0) * 1e-6;
    stats.stages = spans.summary();
    if (m->transport.size() > 1) gatherRankStats(stats);
    return result;
}

/// Every rank's part to rank 0: RenderStats::ranks, and the counters summed over ranks.
void Renderer::gatherRankStats(RenderStats& stats)
{
    const auto parts = m->transport.gather(packRankStats(stats));
    if (m->transport.rank() == 0) mergeRankStats(stats, parts);
}

void checkSamples(const RenderOptions& o, const SampleWork& w)
{
    // Segment indices are 32-bit and DvrFragment::seq keeps its top bit for a flag.
    constexpr double kRaySamples = 1e9;
    const double perRay = w.diagonal / w.dt;
    const bool rayOver = !(perRay <= kRaySamples);
    const bool frameOver = o.maxSamples > 0 && !(w.frameSamples <= o.maxSamples);
    if (!rayOver && !frameOver) return;
    // What sets the step, so that a spacing far from the others reads as the cause it is.
    const std::string spacing = o.spacing ? " (from --spacing)" : " (the input's)";
    const std::string why = "rays take up to " + figureText(perRay) + " samples: a " + figureText(w.diagonal) + " diagonal at " +
                            w.stepText + " x the smallest spacing " + figureText(w.minSpacing) + spacing;
    const double over = rayOver ? perRay / kRaySamples : w.frameSamples / o.maxSamples;
    const double least = o.step * over; // the --step that fits
    // A step over one skips voxels along the finest axis: then the spacing is the cause.
    const std::string fits = "--step " + figureText(least * 1.01) + " or more fits" +
                             (least > 1 ? " (a step coarser than the smallest spacing: that spacing" + spacing + " is what makes rays long)" : "");
    if (rayOver) throw InputError(why + ", over the 1e9 a ray may take; " + fits);
    throw InputError("--width " + std::to_string(w.width) + " --height " + std::to_string(w.height) + ": the frame takes up to " +
                     figureText(w.frameSamples) + " samples, over --max-samples " + figureText(o.maxSamples) + " (" + why + "); " +
                     fits + ", or raise --max-samples");
}

namespace {

bool mappable(double lo, double hi)
{
    return float(lo) < float(hi) && double(float(hi)) - double(float(lo)) >= double(std::numeric_limits<float>::min());
}

} // namespace

std::pair<double, double> transferRange(const storage::VolumeSource& v, const RenderOptions& o)
{
    if (o.tfRange) {
        const auto [lo, hi] = *o.tfRange;
        if (!(lo < hi && std::isfinite(lo) && std::isfinite(hi)))
            throw InputError("--tf-range " + numberText(lo) + "," + numberText(hi) + ": needs LO < HI, both finite");
        if (!mappable(lo, hi))
            throw InputError("--tf-range " + numberText(lo) + "," + numberText(hi) + ": LO and HI must be distinct float32 values at least " +
                             numberText(std::numeric_limits<float>::min()) + " apart (voxels are classified as float32)");
        return *o.tfRange;
    }
    const std::pair<double, double> range = storage::valueRange(v);
    // A constant volume, or one whose values differ by less than float32 maps, has no span to
    // map: center its value in a unit-wide range.
    if (!mappable(range.first, range.second)) return {range.first - 0.5, range.first + 0.5};
    return range;
}

SampleWork sampleWork(const VolumeGeometry& g, const std::string& stepText, double dt, double frameSamples, int width, int height)
{
    const Bounds b = g.bounds();
    return {stepText, g.minSpacing(), hd::length(b.hi - b.lo), dt, frameSamples, width, height};
}

std::size_t bricksInFlight(const RenderOptions& o, bool cuda)
{
    if (o.slots) return o.slots;
    return cuda ? 2 * std::size_t(std::max(o.streams, 1)) + 2 : 2 * std::size_t(workerThreads()) + 2;
}

int workerThreads()
{
    const std::size_t limit = tbb::global_control::active_value(tbb::global_control::max_allowed_parallelism);
    return std::max(1, std::min(tbb::info::default_concurrency(), int(std::min<std::size_t>(limit, 1 << 20))));
}

RenderResult render(const storage::VolumeSource& volume, const RenderOptions& options, pipeline::Transport& transport)
{
    Renderer renderer(volume, options, transport);
    return renderer.render(options.camera);
}

} // namespace vx::stages
