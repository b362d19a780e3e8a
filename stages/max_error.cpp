#include "stages/max_error.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>

#include "pipeline/error.hpp"
#include "pipeline/transport.hpp"
#include "stages/reference.hpp"

namespace vx::stages {
namespace {

double msSince(std::chrono::steady_clock::time_point t0)
{
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

/// What a candidate costs: samples taken plus voxels assembled (a coarser level reads fewer),
/// counted on the calibration frame. Deterministic, unlike a timing on a shared machine.
double cost(const RenderStats& s) { return double(s.samples) + double(s.bytesAssembled) / sizeof(float); }

} // namespace

std::vector<double> maxErrorSteps() { return {4, 3, 2, 1.5, 1, 0.75, 0.5, 0.35, 0.25, 0.125}; }

MaxErrorChoice chooseForMaxError(const storage::VolumeSource& volume, const RenderOptions& options, double maxError,
                                 int calibrationPixels)
{
    if (!(maxError > 0 && maxError <= 1)) throw InputError("--max-error must be in (0, 1] (e.g. 0.0039 for 1/255)");
    const auto t0 = std::chrono::steady_clock::now();
    MaxErrorChoice c;
    // The calibration frame: the same view, the long side at most kCalibrationPixels.
    RenderOptions o = options;
    o.ert = std::max(options.ert, 1.0 - 0.25 * maxError);
    c.ert = o.ert;
    const int W = options.camera.width, H = options.camera.height;
    const int levels = options.store ? int(options.store->levels.size()) : 1;
    // The reference at the finest candidate step (itself sampling at step / 8).
    RenderOptions ro = o;
    ro.step = maxErrorSteps().back();
    // What the calibration costs a pixel, in the renderer's samples along a unit of ray: the
    // reference's, each kReferenceSampleCost of them, and every candidate of every level
    // (an upper bound: the search stops at a level's first step that meets the bound).
    double perPixel = kReferenceSampleCost * kReferenceStepDivisor / ro.step;
    for (double step : maxErrorSteps()) perPixel += levels / step;
    const double pixels = kCalibrationRenders * double(W) * double(H) / options.step / perPixel; // within the budget
    const double scale = std::min({1.0, double(std::max(kMinCalibrationPixels, calibrationPixels)) / double(std::max(W, H)),
                                   std::sqrt(pixels / (double(W) * double(H)))});
    o.camera.width = std::min(W, std::max(kMinCalibrationPixels, int(std::floor(W * scale))));
    o.camera.height = std::min(H, std::max(kMinCalibrationPixels, int(std::floor(H * scale))));
    c.width = o.camera.width;
    c.height = o.camera.height;
    ro.camera = o.camera;
    const auto tr = std::chrono::steady_clock::now();
    RenderResult reference = renderReference(volume, ro);
    const ImageRGBA ref = std::move(reference.image);
    c.referenceSamples = reference.stats.samples;
    c.referenceMs = msSince(tr);

    const double bound = kCalibrationMargin * maxError;
    double bestCost = INFINITY;
    const MaxErrorTrial* best = nullptr;
    c.trials.reserve(std::size_t(levels) * maxErrorSteps().size());
    for (int lod = levels - 1; lod >= 0; --lod) {
        for (double step : maxErrorSteps()) {
            o.step = step;
            o.lod = options.store ? lod : options.lod;
            pipeline::LocalTransport local;
            const RenderResult r = render(volume, o, local);
            const ImageError e = compareImages(r.image, ref);
            c.trials.push_back({step, lod, e.p99, e.maxAbs, e.rmse, r.stats.samples});
            const double k = cost(r.stats);
            if (e.p99 <= bound) {
                if (k < bestCost) bestCost = k, best = &c.trials.back();
                break; // smaller steps at this level cost more
            }
        }
    }
    if (best) {
        c.met = true;
        c.measured = *best;
    } else { // nothing met it: the most accurate candidate
        c.measured = *std::min_element(c.trials.begin(), c.trials.end(),
                                       [](const MaxErrorTrial& a, const MaxErrorTrial& b) { return a.p99 < b.p99; });
    }
    c.step = c.measured.step;
    c.lod = options.store ? c.measured.lod : 0;
    c.totalMs = msSince(t0);
    return c;
}

std::string describe(const MaxErrorChoice& c)
{
    char buf[320];
    std::snprintf(buf, sizeof buf, "%s step %g, lod %d, ert %g: p99 %.3f/255 (max %.3f/255, rmse %.3f/255) on %dx%d against the reference, %zu candidates, %.1f s",
                  c.met ? "chose" : "bound not reached; most accurate:", c.step, c.lod, c.ert, c.measured.p99 * 255, c.measured.maxAbs * 255,
                  c.measured.rmse * 255, c.width, c.height, c.trials.size(), c.totalMs * 1e-3);
    return buf;
}

} // namespace vx::stages
