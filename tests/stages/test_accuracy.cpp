// Accuracy against the double-precision reference (stages/reference.hpp): convergence in the
// step, the default settings' error bound, and the reference's own exactness.
#include <doctest/doctest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <vector>

#include "memory_volume.hpp"
#include "render_helpers.hpp"
#include "pipeline/error.hpp"
#include "pipeline/transport.hpp"
#include "stages/max_error.hpp"
#include "stages/reference.hpp"
#include "stages/render.hpp"

using namespace vx;
using test::constantTf;
using test::renderWith;

namespace {

/// Least-squares slope of y against x.
double slope(const std::vector<double>& x, const std::vector<double>& y)
{
    const double n = double(x.size());
    double sx = 0, sy = 0, sxx = 0, sxy = 0;
    for (std::size_t i = 0; i < x.size(); ++i) sx += x[i], sy += y[i], sxx += x[i] * x[i], sxy += x[i] * y[i];
    return (n * sxy - sx * sy) / (n * sxx - sx * sx);
}

} // namespace

TEST_CASE("reference: a homogeneous medium composites to 1 - (1 - a)^(L / unit) within 1e-12")
{
    const test::HomogeneousMedium scene;
    const auto& volume = scene.volume;
    const double expected = scene.expected;
    for (double step : {0.1, 0.37, 1.0, 2.5}) {
        CAPTURE(step);
        const stages::RenderOptions o = scene.options(step, 24, 20);
        // The image is float: check it within float rounding, and the double composite the
        // reference computes within 1e-12.
        const auto img = stages::renderReference(volume, o).image;
        const auto exact = stages::renderReferenceDouble(volume, o);
        const stages::Camera cam(scene.bounds, o.camera);
        const auto g = cam.rayGen<double>();
        int checked = 0;
        double worst = 0;
        for (int y = 0; y < o.camera.height; ++y)
            for (int x = 0; x < o.camera.width; ++x) {
                hd::Vec3d org, dir;
                g.ray(x, y, org, dir);
                if (!(org.x > 0 && org.x < 19 && org.y > 0 && org.y < 15)) continue;
                ++checked;
                const std::size_t i = (std::size_t(y) * 24 + std::size_t(x)) * 4;
                worst = std::max({worst, std::abs(exact.rgba[i + 3] - expected), std::abs(exact.rgba[i] - scene.rgb[0] * expected),
                                  std::abs(exact.rgba[i + 2] - scene.rgb[2] * expected)});
                CHECK(std::abs(double(img.rgba[i + 3]) - expected) <= 1e-7);
            }
        CHECK(checked > 100);
        CHECK(worst <= 1e-12);
    }
}

TEST_CASE("reference: refuses a volume larger than its memory limit")
{
    const auto volume = test::MemoryVolume::constant({16, 16, 16}, 0.5f);
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 8;
    CHECK_THROWS_AS(stages::renderReference(volume, o, 16 * 16 * 16 * 4 - 1), InputError);
    CHECK_NOTHROW(stages::renderReference(volume, o, 16 * 16 * 16 * 4));
}

TEST_CASE("reference: MIP shows the exact TF color of the largest sample")
{
    // A single bright voxel on an axis-aligned ray a whole number of steps from the entry.
    auto volume = test::MemoryVolume::constant({9, 9, 9}, 0.0f);
    volume.at(4, 4, 4) = 1.0f;
    stages::RenderOptions o;
    o.technique = stages::Technique(vx::hd::Mip{});
    o.camera.width = o.camera.height = 9;
    o.camera.parallel = true;
    o.camera.zoom = 4.0 * std::sqrt(3.0) / 4.5; // parallel scale 4.5 voxels: pixel = 1 voxel
    o.tfRange = std::make_pair(0.0, 1.0);
    const auto img = stages::renderReference(volume, o).image;
    const auto tf = stages::loadTransferFunction("cool-warm");
    const auto hi = tf.color(1.0), lo = tf.color(0.0);
    const float* center = &img.rgba[(4 * 9 + 4) * 4];
    CHECK(center[0] == doctest::Approx(hi[0]).epsilon(1e-6));
    CHECK(center[2] == doctest::Approx(hi[2]).epsilon(1e-6));
    CHECK(center[3] == 1.0f);
    const float* corner = &img.rgba[0];
    CHECK(corner[0] == doctest::Approx(lo[0]).epsilon(1e-6));
}

TEST_CASE("accuracy: the error converges with the step (slope of log error vs log step >= 0.9)")
{
    //! marschner-lobb 41^3, 64x64, oblique view, no early termination; RMSE vs the reference.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {41, 41, 41});
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 64;
    o.camera.azimuth = 30;
    o.camera.elevation = 20;
    o.ert = 1.0;
    // The reference at the finest step of the sweep (itself at step / 8).
    stages::RenderOptions ro = o;
    ro.step = 0.25;
    const auto ref = stages::renderReference(volume, ro).image;
    std::vector<double> logStep, logError;
    for (double step : {2.0, 1.0, 0.5, 0.25}) {
        o.step = step;
        const auto e = stages::compareImages(renderWith(volume, o), ref);
        MESSAGE("step " << step << ": rmse " << e.rmse << ", max " << e.maxAbs * 255 << "/255");
        logStep.push_back(std::log(step));
        logError.push_back(std::log(e.rmse));
    }
    const double s = slope(logStep, logError);
    MESSAGE("convergence slope (log rmse vs log step): " << s);
    CHECK(s >= 0.9);
}

TEST_CASE("accuracy: default settings stay within 1/255 (p99) and 4/255 (max) of the reference")
{
    //! marschner-lobb, default TF (cool-warm), default step and ert, default camera: 96x96 on
    //! 64^3, and 512x512 on 32^3 (the large frame on the small volume: the reference evaluates
    //! the exact TF at every sample of step / 8, so its cost grows with pixels x volume size).
    const auto big = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {64, 64, 64});
    const auto small = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {32, 32, 32});
    for (int size : {96, 512}) {
        CAPTURE(size);
        const auto& volume = size == 96 ? big : small;
        stages::RenderOptions o;
        o.camera.width = o.camera.height = size;
        const auto t0 = std::chrono::steady_clock::now();
        const auto ref = stages::renderReference(volume, o).image;
        const double refMs = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        const auto e = stages::compareImages(renderWith(volume, o), ref);
        MESSAGE(size << "x" << size << ": p99 " << e.p99 * 255 << "/255, max " << e.maxAbs * 255 << "/255, rmse " << e.rmse
                     << " (reference " << refMs << " ms)");
        CHECK(e.p99 <= 1.0 / 255);
        CHECK(e.maxAbs <= 4.0 / 255);
    }
}

TEST_CASE("compareImages: metrics of a known difference, and shapes must match")
{
    stages::ImageRGBA a(4, 5), b(4, 5);
    CHECK(std::isinf(stages::compareImages(a, b).psnr));
    b.rgba[0] = 0.5f;              // one R value off by 0.5
    b.rgba[4 * 7 + 3] = -0.25f;    // one A value off by 0.25
    const auto e = stages::compareImages(b, a);
    CHECK(e.maxAbs == doctest::Approx(0.5));
    CHECK(e.maxAbsChannel[0] == doctest::Approx(0.5));
    CHECK(e.maxAbsChannel[3] == doctest::Approx(0.25));
    CHECK(e.maxAbsChannel[1] == 0);
    CHECK(e.rmse == doctest::Approx(std::sqrt((0.25 + 0.0625) / 80.0)));
    CHECK(e.psnr == doctest::Approx(-10 * std::log10((0.25 + 0.0625) / 80.0)));
    CHECK(e.p99 == doctest::Approx(0.5)); // 2 of 20 pixels differ: above the 99th percentile rank
    stages::ImageRGBA c(5, 4);
    CHECK_THROWS_AS(stages::compareImages(a, c), InputError);
    const auto heat = stages::errorHeatMap(b, a);
    CHECK(heat.rgba[3] == 1.0f);
    CHECK(heat.rgba[0] == 1.0f); // the largest error: white
    CHECK(heat.rgba[4 * 1 + 0] == 0.0f);
}

TEST_CASE("--max-error: the chosen step keeps the full frame's p99 error under E on three scenes")
{
    //! Calibrated on a 48x48 frame, checked on the 96x96 frame against the reference, for
    //! E = 1/255 and 4/255; a looser bound never costs more samples per ray.
    for (auto kind : {storage::SyntheticKind::MarschnerLobb, storage::SyntheticKind::Supernova, storage::SyntheticKind::Shells}) {
        const auto volume = test::MemoryVolume::synthetic(kind, {40, 40, 40});
        stages::RenderOptions o;
        o.camera.width = o.camera.height = 96;
        o.camera.azimuth = 30;
        o.camera.elevation = 20;
        stages::RenderOptions ro = o;
        ro.step = stages::maxErrorSteps().back();
        const auto ref = stages::renderReference(volume, ro).image;
        double previousStep = 0;
        for (double E : {1.0 / 255, 4.0 / 255}) {
            CAPTURE(int(kind));
            CAPTURE(E * 255);
            const stages::MaxErrorChoice c = stages::chooseForMaxError(volume, o, E, 48);
            stages::RenderOptions chosen = o;
            chosen.step = c.step;
            chosen.ert = c.ert;
            const auto e = stages::compareImages(renderWith(volume, chosen), ref);
            MESSAGE("scene " << int(kind) << ", E " << E * 255 << "/255: " << stages::describe(c) << "; full frame p99 "
                             << e.p99 * 255 << "/255, max " << e.maxAbs * 255 << "/255");
            CHECK(c.met);
            CHECK(e.p99 <= E);
            CHECK(c.step >= previousStep);
            previousStep = c.step;
        }
    }
    stages::RenderOptions o;
    const auto volume = test::MemoryVolume::constant({8, 8, 8}, 1.0f);
    CHECK_THROWS_AS(stages::chooseForMaxError(volume, o, 0), InputError);
    CHECK_THROWS_AS(stages::chooseForMaxError(volume, o, 2), InputError);
}

TEST_CASE("--max-error calibrates at a bounded multiple of one render's samples")
{
    //! Samples are what the calibration frame is sized by (counting a reference sample as
    //! kReferenceSampleCost of the renderer's): a frame 4 times larger calibrates on a frame
    //! about 4 times larger, for at most the same multiple of its own render, and still meets E
    //! (frames large enough that the calibration frame's least size does not decide it).
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {40, 40, 40});
    const double E = 4.0 / 255;
    for (int side : {256, 512}) {
        CAPTURE(side);
        stages::RenderOptions o;
        o.camera.width = o.camera.height = side;
        o.camera.azimuth = 30;
        o.camera.elevation = 20;
        o.ert = 1; // (every sample counted in both: the reference terminates no ray)
        o.skipEmpty = false;
        const stages::MaxErrorChoice c = stages::chooseForMaxError(volume, o, E);
        pipeline::LocalTransport local;
        const std::int64_t one = stages::render(volume, o, local).stats.samples;
        double calibration = stages::kReferenceSampleCost * double(c.referenceSamples);
        for (const stages::MaxErrorTrial& t : c.trials) calibration += double(t.samples);
        MESSAGE(side << "x" << side << ": " << stages::describe(c) << "; " << calibration / double(one) << " renders");
        CHECK(c.met);
        // The calibration frame's rays cross the same view at a coarser pixel pitch: their mean
        // length matches the full frame's to a few percent, not exactly.
        CHECK(calibration <= 1.1 * stages::kCalibrationRenders * double(one));
        CHECK(c.width < side / 4);
    }
}
