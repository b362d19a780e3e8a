#include "stages/render.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include <tbb/info.h>
#include <tbb/parallel_for.h>

#include "pipeline/error.hpp"
#include "pipeline/mapreduce.hpp"
#include "stages/frame_plan.hpp"
#include "stages/mappers.hpp"
#include "stages/transfer_table.hpp"

namespace vx::stages {
namespace {

namespace trace = pipeline::trace;

VolumeGeometry geometryOf(const storage::VolumeInfo& info, const RenderOptions& o)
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

void validateCamera(const CameraOptions& c)
{
    if (c.width < 1 || c.height < 1) throw InputError("--width and --height must be at least 1");
    if (c.width > 32768 || c.height > 32768) throw InputError("--width and --height must be at most 32768");
}

void validate(const RenderOptions& o, const VolumeGeometry& g, double dt)
{
    validateCamera(o.camera);
    if (!(o.step > 0) || !std::isfinite(o.step)) throw InputError("--step must be a positive number");
    if (!(o.ert > 0 && o.ert <= 1)) throw InputError("--ert must be in (0, 1]");
    if (o.opacityUnit && (!(*o.opacityUnit > 0) || !std::isfinite(*o.opacityUnit)))
        throw InputError("--opacity-unit must be a positive number");
    if (o.brickSize < 1 || o.brickSize > 4096) throw InputError("--brick must be in [1, 4096]");
    if (o.tfRange && !(o.tfRange->first < o.tfRange->second && std::isfinite(o.tfRange->first) && std::isfinite(o.tfRange->second)))
        throw InputError("--tf-range needs LO < HI, both finite");
    // Segment indices are 32-bit and DvrFragment::seq keeps its top bit for a flag: bound the
    // samples on the longest ray (the diagonal).
    const Bounds b = g.bounds();
    const double diagonal = hd::length(b.hi - b.lo);
    if (diagonal / dt > 1e9)
        throw InputError("--step is too small for this volume (over 1e9 samples per ray)");
}

} // namespace

struct Renderer::State {
    using DvrJob = pipeline::MapReduce<BrickSource, DvrMapper, OverReducer>;
    using MipJob = pipeline::MapReduce<BrickSource, MipMapper, MaxReducer>;

    const storage::VolumeSource& volume;
    RenderOptions options;
    pipeline::Transport& transport;
    VolumeGeometry geometry;
    double dt = 0, unit = 1;
    std::pair<double, double> range;
    std::unique_ptr<TransferTable> table;
    std::vector<std::vector<BrickRange>> brickRanges; ///< [level][brick]
    std::vector<const storage::VolumeSource*> levels;  ///< level of detail k
    std::unique_ptr<pipeline::KeyPartition> partition;
    std::unique_ptr<DvrJob> dvr;
    std::unique_ptr<MipJob> mip;
    std::vector<hd::RaySetup<float>> rays; ///< per pixel, recomputed each frame

    State(const storage::VolumeSource& v, const RenderOptions& o, pipeline::Transport& t)
        : volume(v), options(o), transport(t), geometry(geometryOf(v.info(), o))
    {
        dt = o.step * geometry.minSpacing();
        validate(o, geometry, dt);
        unit = o.opacityUnit.value_or(geometry.minSpacing());
        if (o.tfRange) {
            range = *o.tfRange;
        } else {
            range = storage::valueRange(v);
            // A constant volume has no span to map: center the value in a unit-wide range.
            if (!(range.second > range.first)) range = {range.first - 0.5, range.first + 0.5};
        }
        const TransferFunction tf = o.transferFunction.colors.empty() ? loadTransferFunction("cool-warm") : o.transferFunction;
        table = std::make_unique<TransferTable>(tf, range.first, range.second, dt / unit);
        levels.push_back(&v);
        if (o.store)
            for (std::size_t k = 1; k < o.store->levels.size(); ++k) levels.push_back(o.store->levels[k].get());
        if (o.lod >= int(levels.size()))
            throw InputError("--lod " + std::to_string(o.lod) + ": the input has levels 0.." + std::to_string(levels.size() - 1));
        if (!(o.lodPixels > 0) || !std::isfinite(o.lodPixels)) throw InputError("--lod-pixels must be a positive number");
    }

    /// Level of detail for each brick, its data box at that level, and skipping by the
    /// store's statistics (bricks whose values map to zero opacity are never read).
    void assignLevels(FramePlan& plan, const Camera& camera, RenderStats& stats) const
    {
        const storage::OpenedStore* store = options.store;
        const bool statsUsable = store && options.brickSize == store->chunk && options.skipEmpty;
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
                    const std::int64_t d0 = std::max<std::int64_t>(0, std::int64_t(std::floor(double(t.lo[a]) * f + off)));
                    const std::int64_t d1 = std::min<std::int64_t>(n[a] - 1, std::int64_t(std::ceil(double(t.hi[a]) * f + off)) + 1);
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
                    if (st[i] <= st[i + 1] && (options.mode == RenderMode::Mip || table->anyAlpha(st[i], st[i + 1])))
                        return false;
                }
        return true;
    }

    pipeline::MapReduceConfig config() const
    {
        pipeline::MapReduceConfig cfg;
        const std::size_t threads = std::size_t(std::max(1, tbb::info::default_concurrency()));
        cfg.slots = options.slots ? options.slots : 2 * threads + 2;
        cfg.loadConcurrency = 2; // HDF5 reads serialize inside; raw reads and conversion overlap
        return cfg;
    }

    template <class Job, class Mapper, class Reducer, class Stitch>
    pipeline::MapReduceStats runFrame(std::unique_ptr<Job>& job, BrickSource& source, Mapper& mapper,
                                      const Reducer& reducer, Stitch&& stitch)
    {
        if (!job) job = std::make_unique<Job>(config(), *partition, transport);
        const auto& out = job->run(source, mapper, reducer);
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
};

Renderer::Renderer(const storage::VolumeSource& volume, const RenderOptions& options, pipeline::Transport& transport)
    : m(std::make_unique<State>(volume, options, transport))
{
}

Renderer::~Renderer() = default;

RenderResult Renderer::render(const CameraOptions& cameraOptions)
{
    validateCamera(cameraOptions);
    const std::uint64_t t0 = trace::nowNs();
    const bool tracing = trace::enabled();
    if (!tracing) trace::setEnabled(true);
    trace::clear();

    RenderResult result;
    RenderStats& stats = result.stats;
    stats.valueRange = m->range;

    const Camera camera(m->geometry.bounds(), cameraOptions);
    FramePlan plan;
    {
        trace::ScopedSpan span("plan");
        plan = planFrame(m->geometry, m->options.brickSize, camera);
    }
    stats.bricksTotal = plan.bricksTotal;
    stats.bricksOutsideView = plan.bricksOutsideView;
    m->assignLevels(plan, camera, stats);
    if (m->brickRanges.size() != m->levels.size() || m->brickRanges[0].size() != std::size_t(plan.bricksTotal))
        m->brickRanges.assign(m->levels.size(), std::vector<BrickRange>(std::size_t(plan.bricksTotal)));
    stats.bricksPerLevel.assign(m->levels.size(), 0);
    for (const BrickTask& t : plan.bricks) ++stats.bricksPerLevel[std::size_t(t.level)];
    stats.bricksRead = std::int64_t(plan.bricks.size());
    std::vector<storage::VolumeSource::IoCounters> ioBefore;
    for (const auto* level : m->levels) ioBefore.push_back(level->ioCounters());

    const int W = cameraOptions.width, H = cameraOptions.height;
    if (!m->partition || m->partition->numKeys() != std::uint64_t(W) * std::uint64_t(H)) {
        m->dvr.reset();
        m->mip.reset();
        m->partition = std::make_unique<pipeline::KeyPartition>(std::uint32_t(W), std::uint32_t(H), m->transport.size(),
                                                                m->options.partition);
    }

    FrameContext ctx;
    const hd::VolumeFrame<double> vf = m->geometry.frame();
    ctx.volume = {hd::Vec3f::from(vf.origin), hd::Vec3f::from(vf.invSpacing), hd::Vec3f::from(vf.extent)};
    {
        // Every brick a ray crosses needs the same entry point and length: compute them once.
        trace::ScopedSpan span("rays");
        m->rays.resize(std::size_t(W) * std::size_t(H));
        const hd::RayGen<float> gen = camera.rayGen<float>();
        tbb::parallel_for(0, H, [&](int y) {
            for (int x = 0; x < W; ++x) {
                hd::Vec3f o, d;
                gen.ray(x, y, o, d);
                hd::setupRay(o, d, ctx.volume, m->rays[std::size_t(y) * std::size_t(W) + std::size_t(x)]);
            }
        });
        ctx.rays = m->rays.data();
    }
    ctx.grid = {float(m->dt), float(m->dt)};
    ctx.tf = m->table->view();
    ctx.table = m->table.get();
    ctx.invUnit = float(1.0 / m->unit);
    ctx.stopT = float(1.0 - m->options.ert);
    ctx.width = W;
    ctx.height = H;
    ctx.skipEmpty = m->options.skipEmpty;
    ctx.packets = m->options.packets;

    BrickSource source(m->levels, plan.bricks, m->brickRanges);
    MapperCounters counters;
    if (m->transport.rank() == 0) result.image = ImageRGBA(W, H);
    float* pixels = result.image.rgba.data();
    const TransferTable& table = *m->table;

    if (m->options.mode == RenderMode::Dvr) {
        DvrMapper mapper(ctx, counters);
        stats.mapReduce = m->runFrame(m->dvr, source, mapper, OverReducer{}, [&](pipeline::Key key, const PixelRgba& p) {
            float* px = pixels + std::size_t(key) * 4;
            px[0] = p.r, px[1] = p.g, px[2] = p.b, px[3] = p.a;
        });
    } else {
        MipMapper mapper(ctx, counters);
        stats.mapReduce = m->runFrame(m->mip, source, mapper, MaxReducer{}, [&](pipeline::Key key, const PixelMax& p) {
            if (!p.hit) return;
            const auto rgb = table.color(p.value);
            float* px = pixels + std::size_t(key) * 4;
            px[0] = rgb[0], px[1] = rgb[1], px[2] = rgb[2], px[3] = 1.0f;
        });
    }
    stats.bricksCast = counters.bricksCast.load();
    stats.bricksEmpty = counters.bricksEmpty.load() + stats.bricksSkippedByStats;
    for (std::size_t k = 0; k < m->levels.size(); ++k) {
        const auto now = m->levels[k]->ioCounters();
        stats.io.bytesRead += now.bytesRead - ioBefore[k].bytesRead;
        stats.io.bytesDecoded += now.bytesDecoded - ioBefore[k].bytesDecoded;
        stats.io.cacheHits += now.cacheHits - ioBefore[k].cacheHits;
        stats.io.cacheMisses += now.cacheMisses - ioBefore[k].cacheMisses;
    }
    stats.samples = counters.samples.load();
    stats.fragments = std::int64_t(stats.mapReduce.valuesEmitted);
    stats.bytesAssembled = source.bytesRead();
    stats.wallMs = double(trace::nowNs() - t0) * 1e-6;
    stats.stages = trace::summarize(trace::collect());
    if (!tracing) trace::setEnabled(false);
    return result;
}

RenderResult render(const storage::VolumeSource& volume, const RenderOptions& options, pipeline::Transport& transport)
{
    Renderer renderer(volume, options, transport);
    return renderer.render(options.camera);
}

} // namespace vx::stages
