#include "stages/reference.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <string>
#include <type_traits>
#include <variant>
#include <vector>

#include <tbb/blocked_range.h>
#include <tbb/combinable.h>
#include <tbb/parallel_for.h>

#include "gpu/hd/techniques.hpp"
#include "pipeline/error.hpp"
#include "stages/frame_plan.hpp"
#include "storage/progress.hpp"

namespace vx::stages {
namespace {

/// The transfer function evaluated exactly, in double, as a Classifier for the techniques'
/// marches and stitches: no table, the step opacity corrected with pow per call.
struct ExactClassifier {
    const TransferFunction* tf;
    double lo, invSpan;     ///< normalized x = (v - lo) * invSpan
    double stepOverUnit;    ///< interior segments: dt / unit

    void evaluate(double v, double rgb[3], double& a) const
    {
        const double x = std::clamp((v - lo) * invSpan, 0.0, 1.0);
        const auto c = tf->color(x);
        rgb[0] = c[0];
        rgb[1] = c[1];
        rgb[2] = c[2];
        a = std::clamp(tf->alpha(x), 0.0, 1.0);
    }
    void classify(double v, double rgb[3], double& aStep, double& aUnit) const
    {
        evaluate(v, rgb, aUnit);
        aStep = aUnit >= 1.0 ? 1.0 : 1.0 - std::pow(1.0 - aUnit, stepOverUnit);
    }
    void classifyStep(double v, double rgba[4]) const
    {
        double a;
        evaluate(v, rgba, a);
        rgba[3] = a >= 1.0 ? 1.0 : 1.0 - std::pow(1.0 - a, stepOverUnit);
    }
};

void validate(const RenderOptions& o, const VolumeGeometry& g, double dt)
{
    const CameraOptions& c = o.camera;
    validateFrameOptions(o, g);
    // Every ray marches the whole volume's box: at most its diagonal.
    const Bounds b = g.bounds();
    const double diagonal = hd::length(b.hi - b.lo);
    checkSamples(o, sampleWork(g, "the reference's step (--step " + numberText(o.step) + " / " + std::to_string(int(kReferenceStepDivisor)) + ")",
                               dt, double(c.width) * double(c.height) * (diagonal / dt + 1), c.width, c.height));
}

/// Linear interpolation through a few colors: black, purple, red, yellow, white.
std::array<float, 3> heat(double t)
{
    static constexpr float stops[5][3] = {{0, 0, 0}, {0.35f, 0.05f, 0.55f}, {0.85f, 0.15f, 0.15f}, {1, 0.85f, 0.1f}, {1, 1, 1}};
    t = std::clamp(t, 0.0, 1.0) * 4.0;
    const int i = std::min(3, int(t));
    const float w = float(t - i);
    return {stops[i][0] + (stops[i + 1][0] - stops[i][0]) * w, stops[i][1] + (stops[i + 1][1] - stops[i][1]) * w,
            stops[i][2] + (stops[i + 1][2] - stops[i][2]) * w};
}

void requireSameShape(const ImageRGBA& a, const ImageRGBA& b)
{
    if (a.width != b.width || a.height != b.height)
        throw InputError("images differ in shape: " + std::to_string(a.width) + "x" + std::to_string(a.height) + " vs " +
                         std::to_string(b.width) + "x" + std::to_string(b.height));
    VX_CHECK(a.rgba.size() == std::size_t(a.width) * std::size_t(a.height) * 4 && b.rgba.size() == a.rgba.size());
}

/// |a - b|, with a non-finite value on either side counted as a full-scale error.
double absError(float a, float b)
{
    if (!std::isfinite(a) || !std::isfinite(b)) return 1.0;
    return std::abs(double(a) - double(b));
}

double percentile99(std::vector<double>& v)
{
    if (v.empty()) return 0;
    // Nearest rank: the smallest value with at least 99 % of the values at or below it.
    const std::size_t k = std::size_t(std::ceil(0.99 * double(v.size()))) - 1;
    std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(k), v.end());
    return v[k];
}

} // namespace

ImageRGBA64 renderReferenceDouble(const storage::VolumeSource& volume, const RenderOptions& options, std::uint64_t maxBytes,
                                  RenderStats* stats)
{
    const auto t0 = std::chrono::steady_clock::now();
    const storage::VolumeInfo& info = volume.info();
    const VolumeGeometry geometry = volumeGeometry(info, options);
    const double dt = options.step / kReferenceStepDivisor * geometry.minSpacing();
    validate(options, geometry, dt);
    const double unit = options.opacityUnit.value_or(geometry.defaultOpacityUnit());

    const std::uint64_t voxels = std::uint64_t(info.voxelCount());
    const std::uint64_t bytes = voxels * sizeof(float);
    if (voxels > std::uint64_t(std::numeric_limits<std::int64_t>::max() / 4) || bytes > maxBytes)
        throw InputError(info.name + ": --reference holds the whole volume as float in memory: " + std::to_string(bytes >> 20) +
                         " MiB exceeds the limit of " + std::to_string(maxBytes >> 20) + " MiB");

    const std::pair<double, double> range = transferRange(volume, options);
    const TransferFunction tf =
        (options.transferFunction.colors.empty() ? loadTransferFunction("cool-warm") : options.transferFunction).overRange(range.first, range.second);
    const ExactClassifier classifier{&tf, range.first, 1.0 / (range.second - range.first), dt / unit};

    // The whole volume as one brick, read in z-slabs (x fastest, as BrickView expects).
    const std::int64_t nx = info.dims[0], ny = info.dims[1], nz = info.dims[2];
    std::vector<float> data(static_cast<std::size_t>(voxels));
    {
        const std::int64_t slice = nx * ny;
        const std::int64_t slab = std::max<std::int64_t>(1, (std::int64_t(64) << 20) / (slice * 4));
        for (std::int64_t z = 0; z < nz; z += slab) {
            const std::int64_t n = std::min(slab, nz - z);
            volume.read({0, 0, z}, {nx, ny, n}, std::span<float>(data.data() + z * slice, std::size_t(n * slice)));
        }
    }
    const hd::BrickView view{data.data(), int(nx), int(ny), int(nz), long(nx), long(nx * ny), hd::Vec3f{0, 0, 0}};

    const Camera camera(geometry.bounds(), options.camera);
    const hd::RayGen<double> gen = camera.rayGen<double>();
    const hd::VolumeFrame<double> vf = geometry.frame();
    const hd::SegmentGrid<double> grid{dt, dt};
    const double invUnit = 1.0 / unit;
    const double stopT = -1.0; // never: transmittance stays >= 0

    const int W = options.camera.width, H = options.camera.height;
    ImageRGBA64 image{W, H, std::vector<double>(std::size_t(W) * std::size_t(H) * 4, 0.0)};
    double* pixels = image.rgba.data();
    tbb::combinable<long> samples([] { return 0L; });
    // The technique's own march over the whole ray, in double, with the exact transfer
    // function; the whole ray's result is the pixel.
    validateTechnique(options.technique);
    const hd::MarchParams<double, ExactClassifier> march{classifier, hd::PreintTable{nullptr, 0, 0, 0}, invUnit, stopT,
                                                          camera.direction() * -1.0, vf.invSpacing};
    // The exact transfer function costs far more a sample than the renderer's table: a
    // reference of more than kProgressSamples (every ray across the whole volume) takes long
    // enough to say how far it is.
    constexpr double kProgressSamples = 1e7;
    const Bounds box = geometry.bounds();
    const bool worthShowing = double(W) * double(H) * hd::length(box.hi - box.lo) / dt > kProgressSamples;
    storage::ProgressBar progress("reference", std::uint64_t(W) * std::uint64_t(H), options.progress && worthShowing, "rays");
    std::visit(
        [&](const auto& tech) {
            using Tech = std::decay_t<decltype(tech)>;
            tbb::parallel_for(tbb::blocked_range<int>(0, H, 1), [&](const tbb::blocked_range<int>& rows) {
                long& taken = samples.local();
                for (int y = rows.begin(); y != rows.end(); ++y)
                    for (int x = 0; x < W; ++x) {
                        hd::Vec3d o, d;
                        gen.ray(x, y, o, d);
                        hd::RaySetup<double> ray;
                        if (!hd::setupRay(o, d, vf, ray)) continue;
                        const hd::RaySpan<double> span = hd::wholeSpan<Tech::kSamples>(ray, grid);
                        auto partial = tech.template start<double>();
                        tech.march(ray, span, view, march, nullptr, partial, taken);
                        tech.stitch(tech.resolve(partial), classifier, pixels + (std::size_t(y) * std::size_t(W) + std::size_t(x)) * 4);
                    }
                progress.add(std::uint64_t(rows.size()) * std::uint64_t(W));
            });
        },
        options.technique);
    progress.finish();
    if (stats) {
        stats->valueRange = range;
        stats->samples = samples.combine([](long a, long b) { return a + b; });
        stats->bricksTotal = stats->bricksCast = stats->bricksRead = 1;
        stats->bytesAssembled = bytes;
        stats->wallMs = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    }
    return image;
}

RenderResult renderReference(const storage::VolumeSource& volume, const RenderOptions& options, std::uint64_t maxBytes)
{
    const auto t0 = std::chrono::steady_clock::now();
    RenderResult result;
    const ImageRGBA64 exact = renderReferenceDouble(volume, options, maxBytes, &result.stats);
    result.image = ImageRGBA(exact.width, exact.height);
    for (std::size_t i = 0; i < exact.rgba.size(); ++i) result.image.rgba[i] = float(exact.rgba[i]);
    result.stats.wallMs = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    return result;
}

ImageError compareImages(const ImageRGBA& test, const ImageRGBA& ref)
{
    requireSameShape(test, ref);
    ImageError e;
    e.width = test.width;
    e.height = test.height;
    const std::size_t pixels = std::size_t(test.width) * std::size_t(test.height);
    std::array<std::vector<double>, 4> channel;
    for (auto& c : channel) c.resize(pixels);
    std::vector<double> pixelMax(pixels);
    std::array<double, 4> sq{};
    for (std::size_t p = 0; p < pixels; ++p) {
        double m = 0;
        for (std::size_t c = 0; c < 4; ++c) {
            const float a = test.rgba[4 * p + c], b = ref.rgba[4 * p + c];
            if (!std::isfinite(a) || !std::isfinite(b)) ++e.nonFinite;
            const double d = absError(a, b);
            channel[c][p] = d;
            sq[c] += d * d;
            e.maxAbsChannel[c] = std::max(e.maxAbsChannel[c], d);
            m = std::max(m, d);
        }
        pixelMax[p] = m;
    }
    double total = 0;
    for (std::size_t c = 0; c < 4; ++c) {
        total += sq[c];
        e.rmseChannel[c] = pixels ? std::sqrt(sq[c] / double(pixels)) : 0.0;
        e.maxAbs = std::max(e.maxAbs, e.maxAbsChannel[c]);
        e.p99Channel[c] = percentile99(channel[c]);
    }
    const double mse = pixels ? total / double(4 * pixels) : 0.0;
    e.rmse = std::sqrt(mse);
    e.psnr = mse > 0 ? -10.0 * std::log10(mse) : std::numeric_limits<double>::infinity();
    e.p99 = percentile99(pixelMax);
    return e;
}

ImageRGBA errorHeatMap(const ImageRGBA& test, const ImageRGBA& ref, double scale)
{
    requireSameShape(test, ref);
    const std::size_t pixels = std::size_t(test.width) * std::size_t(test.height);
    std::vector<double> err(pixels);
    double largest = 0;
    for (std::size_t p = 0; p < pixels; ++p) {
        double m = 0;
        for (std::size_t c = 0; c < 4; ++c) m = std::max(m, absError(test.rgba[4 * p + c], ref.rgba[4 * p + c]));
        err[p] = m;
        largest = std::max(largest, m);
    }
    if (!(scale > 0)) scale = largest;
    ImageRGBA out(test.width, test.height);
    for (std::size_t p = 0; p < pixels; ++p) {
        const auto c = heat(scale > 0 ? err[p] / scale : 0.0);
        out.rgba[4 * p + 0] = c[0];
        out.rgba[4 * p + 1] = c[1];
        out.rgba[4 * p + 2] = c[2];
        out.rgba[4 * p + 3] = 1.0f;
    }
    return out;
}

} // namespace vx::stages
