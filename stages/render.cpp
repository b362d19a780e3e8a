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

void validate(const RenderOptions& o, const VolumeGeometry& g, double dt)
{
    const CameraOptions& c = o.camera;
    if (c.width < 1 || c.height < 1) throw InputError("--width and --height must be at least 1");
    if (c.width > 32768 || c.height > 32768) throw InputError("--width and --height must be at most 32768");
    if (!(o.step > 0) || !std::isfinite(o.step)) throw InputError("--step must be a positive number");
    if (!(o.ert > 0 && o.ert <= 1)) throw InputError("--ert must be in (0, 1]");
    if (o.opacityUnit && (!(*o.opacityUnit > 0) || !std::isfinite(*o.opacityUnit)))
        throw InputError("--opacity-unit must be a positive number");
    if (o.brickSize < 1 || o.brickSize > 4096) throw InputError("--brick must be in [1, 4096]");
    if (o.tfRange && !(o.tfRange->first < o.tfRange->second && std::isfinite(o.tfRange->first) && std::isfinite(o.tfRange->second)))
        throw InputError("--tf-range needs LO < HI, both finite");
    // Segment indices are 32-bit: bound the samples on the longest ray (the diagonal).
    const Bounds b = g.bounds();
    const double diagonal = hd::length(b.hi - b.lo);
    if (diagonal / dt > 1e9) throw InputError("--step is too small for this volume (over 1e9 samples per ray)");
}

template <class Mapper, class Reducer, class Stitch>
pipeline::MapReduceStats runFrame(const pipeline::MapReduceConfig& cfg, const pipeline::KeyPartition& partition,
                                  pipeline::Transport& transport, BrickSource& source, Mapper& mapper,
                                  const Reducer& reducer, Stitch&& stitch)
{
    pipeline::MapReduce<BrickSource, Mapper, Reducer> mr(cfg, partition, transport);
    auto out = mr.run(source, mapper, reducer);
    {
        trace::ScopedSpan span("stitch");
        const auto parts = transport.gather(std::as_bytes(std::span(out.results)));
        for (std::size_t rank = 0; rank < parts.size(); ++rank) {
            const auto* results = reinterpret_cast<const typename Reducer::Result*>(parts[rank].data());
            const std::size_t n = parts[rank].size() / sizeof(typename Reducer::Result);
            VX_CHECK(n == partition.ownedCount(int(rank)));
            tbb::parallel_for(std::size_t(0), n, [&](std::size_t i) {
                stitch(partition.keyAt(int(rank), std::uint32_t(i)), results[i]);
            });
        }
    }
    return out.stats;
}

} // namespace

RenderResult render(const storage::VolumeSource& volume, const RenderOptions& o, pipeline::Transport& transport)
{
    const std::uint64_t t0 = trace::nowNs();
    const bool tracing = trace::enabled();
    if (!tracing) trace::setEnabled(true);
    trace::clear();

    const storage::VolumeInfo& info = volume.info();
    const VolumeGeometry geometry = geometryOf(info, o);
    const double dt = o.step * geometry.minSpacing();
    validate(o, geometry, dt);
    const double unit = o.opacityUnit.value_or(geometry.minSpacing());

    RenderResult result;
    RenderStats& stats = result.stats;

    std::pair<double, double> range;
    if (o.tfRange) {
        range = *o.tfRange;
    } else {
        trace::ScopedSpan span("range");
        range = storage::valueRange(volume);
        // A constant volume has no span to map: center the value in a unit-wide range.
        if (!(range.second > range.first)) range = {range.first - 0.5, range.first + 0.5};
    }
    stats.valueRange = range;
    const TransferFunction tf = o.transferFunction.colors.empty() ? loadTransferFunction("cool-warm") : o.transferFunction;
    const TransferTable table(tf, range.first, range.second, dt / unit);

    const Camera camera(geometry.bounds(), o.camera);
    FramePlan plan;
    {
        trace::ScopedSpan span("plan");
        plan = planFrame(geometry, o.brickSize, camera);
    }
    stats.bricksTotal = plan.bricksTotal;
    stats.bricksOutsideView = plan.bricksOutsideView;

    FrameContext ctx;
    ctx.rays = camera.rayGen<float>();
    const hd::VolumeFrame<double> vf = geometry.frame();
    ctx.volume = {hd::Vec3f::from(vf.origin), hd::Vec3f::from(vf.invSpacing), hd::Vec3f::from(vf.extent)};
    ctx.grid = {float(dt), float(dt)};
    ctx.tf = table.view();
    ctx.table = &table;
    ctx.invUnit = float(1.0 / unit);
    ctx.stopT = float(1.0 - o.ert);
    ctx.width = o.camera.width;
    ctx.height = o.camera.height;

    const pipeline::KeyPartition partition(std::uint32_t(ctx.width), std::uint32_t(ctx.height), transport.size(), o.partition);
    pipeline::MapReduceConfig cfg;
    const std::size_t threads = std::size_t(std::max(1, tbb::info::default_concurrency()));
    cfg.slots = o.slots ? o.slots : 2 * threads + 2;
    cfg.loadConcurrency = 2; // HDF5 reads serialize inside; raw reads and conversion overlap

    BrickSource source(volume, plan.bricks);
    MapperCounters counters;
    const bool root = transport.rank() == 0;
    if (root) result.image = ImageRGBA(ctx.width, ctx.height);
    float* pixels = result.image.rgba.data();

    if (o.mode == RenderMode::Dvr) {
        DvrMapper mapper(ctx, counters);
        stats.mapReduce = runFrame(cfg, partition, transport, source, mapper, OverReducer{},
                                   [&](pipeline::Key key, const PixelRgba& p) {
                                       float* px = pixels + std::size_t(key) * 4;
                                       px[0] = p.r, px[1] = p.g, px[2] = p.b, px[3] = p.a;
                                   });
    } else {
        MipMapper mapper(ctx, counters);
        stats.mapReduce = runFrame(cfg, partition, transport, source, mapper, MaxReducer{},
                                   [&](pipeline::Key key, const PixelMax& p) {
                                       if (!p.hit) return;
                                       const auto rgb = table.color(p.value);
                                       float* px = pixels + std::size_t(key) * 4;
                                       px[0] = rgb[0], px[1] = rgb[1], px[2] = rgb[2], px[3] = 1.0f;
                                   });
    }
    stats.bricksCast = counters.bricksCast.load();
    stats.bricksEmpty = counters.bricksEmpty.load();
    stats.samples = counters.samples.load();
    stats.fragments = std::int64_t(stats.mapReduce.valuesEmitted);
    stats.bytesRead = source.bytesRead();
    stats.wallMs = double(trace::nowNs() - t0) * 1e-6;
    stats.stages = trace::summarize(trace::collect());
    if (!tracing) trace::setEnabled(false);
    return result;
}

} // namespace vx::stages
