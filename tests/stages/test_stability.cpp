// Stability where methods fail (issue 6): coarse steps against sharp transfer functions
// (--preintegrate), wood-grain banding (--jitter), cameras and rays at the edges of the
// geometry, hostile voxel values, degenerate and extreme volumes, and the early-termination
// bound. Most cases compare against the double-precision reference (stages/reference.hpp).
#include <doctest/doctest.h>
#include <tbb/global_control.h>

#include <algorithm>
#include <cfloat>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <vector>

#include "memory_volume.hpp"
#include "render_helpers.hpp"
#include "pipeline/error.hpp"
#include "pipeline/transport.hpp"
#include "stages/reference.hpp"
#include "stages/render.hpp"
#include "storage/volume.hpp"

using namespace vx;
using test::maxAbsDiff;
using test::renderWith;

namespace {

constexpr double k255 = 1.0 / 255.0;

/// value = z / (nz - 1): along z the field is linear, and trilinear interpolation keeps it so.
test::MemoryVolume rampZ(std::int64_t n)
{
    std::vector<float> v(std::size_t(n * n * n));
    for (std::int64_t z = 0; z < n; ++z)
        for (std::int64_t i = 0; i < n * n; ++i) v[std::size_t(z * n * n + i)] = float(double(z) / double(n - 1));
    return test::MemoryVolume({n, n, n}, std::move(v));
}

/// Opacity 0 except a spike of peak `peak` and half-width `half` at 0.5; a color ramp.
stages::TransferFunction spikeTf(double peak, double half)
{
    stages::TransferFunction tf;
    tf.name = "spike";
    tf.colors = {{0, 1, 0.5, 0}, {1, 0, 0.5, 1}};
    tf.opacity = {{0, 0}, {0.5 - half, 0}, {0.5, peak}, {0.5 + half, 0}, {1, 0}};
    return tf;
}

/// A surface-like transfer function: transparent below 0.4, opacity 0.6 above 0.6.
stages::TransferFunction edgeTf()
{
    stages::TransferFunction tf;
    tf.name = "edge";
    tf.colors = {{0, 0.2, 0.4, 1}, {0.5, 1, 1, 1}, {1, 1, 0.3, 0.1}};
    tf.opacity = {{0, 0}, {0.4, 0}, {0.6, 0.6}, {1, 0.6}};
    return tf;
}

/// Parallel projection along the view axis with one pixel per voxel on an n^3 volume of unit
/// spacing: pixel centers land on integer voxel coordinates (brick faces, edges, the volume's
/// own faces) when the view is along an axis.
stages::RenderOptions voxelAlignedOrtho(std::int64_t n)
{
    stages::RenderOptions o;
    o.camera.width = o.camera.height = int(n);
    o.camera.parallel = true;
    const double radius = 0.5 * std::sqrt(3.0) * double(n - 1);
    o.camera.zoom = 2.0 * radius / double(n);
    return o;
}

/// Lag-1 correlation of the alpha error between horizontal neighbours (over covered pixels):
/// near 1 for bands (the error varies slowly across the image), near 0 for noise.
double neighbourCorrelation(const stages::ImageRGBA& test, const stages::ImageRGBA& ref)
{
    std::vector<double> a, b;
    for (int y = 0; y < test.height; ++y)
        for (int x = 0; x + 1 < test.width; ++x) {
            const std::size_t i = (std::size_t(y) * std::size_t(test.width) + std::size_t(x)) * 4 + 3;
            if (ref.rgba[i] <= 0 && ref.rgba[i + 4] <= 0) continue;
            a.push_back(double(test.rgba[i]) - double(ref.rgba[i]));
            b.push_back(double(test.rgba[i + 4]) - double(ref.rgba[i + 4]));
        }
    const double n = double(a.size());
    double ma = 0, mb = 0;
    for (std::size_t i = 0; i < a.size(); ++i) ma += a[i], mb += b[i];
    ma /= n, mb /= n;
    double sab = 0, saa = 0, sbb = 0;
    for (std::size_t i = 0; i < a.size(); ++i) {
        sab += (a[i] - ma) * (b[i] - mb);
        saa += (a[i] - ma) * (a[i] - ma);
        sbb += (b[i] - mb) * (b[i] - mb);
    }
    return saa > 0 && sbb > 0 ? sab / std::sqrt(saa * sbb) : 0.0;
}

/// compareImages over the pixels at least `border` pixels from the image's edge.
stages::ImageError compareInterior(const stages::ImageRGBA& test, const stages::ImageRGBA& ref, int border)
{
    const int w = test.width - 2 * border, h = test.height - 2 * border;
    stages::ImageRGBA a(w, h), b(w, h);
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
            for (int c = 0; c < 4; ++c) {
                const std::size_t from = ((std::size_t(y + border) * std::size_t(test.width)) + std::size_t(x + border)) * 4 + std::size_t(c);
                const std::size_t to = (std::size_t(y) * std::size_t(w) + std::size_t(x)) * 4 + std::size_t(c);
                a.rgba[to] = test.rgba[from];
                b.rgba[to] = ref.rgba[from];
            }
    return stages::compareImages(a, b);
}

bool allFinite(const stages::ImageRGBA& img)
{
    return std::all_of(img.rgba.begin(), img.rgba.end(), [](float v) { return std::isfinite(v); });
}

double maxAlpha(const stages::ImageRGBA& img)
{
    double m = 0;
    for (std::size_t i = 3; i < img.rgba.size(); i += 4) m = std::max(m, double(img.rgba[i]));
    return m;
}

} // namespace

TEST_CASE("coarse steps miss a narrow opacity spike, --preintegrate keeps the error bounded")
{
    //! A linear ramp along the view axis through a transfer function whose opacity is a spike
    //! 0.02 wide (1.3 voxels of the ramp): at step 4 the midpoint samples straddle it.
    const auto volume = rampZ(65);
    stages::RenderOptions o = voxelAlignedOrtho(65);
    o.camera.width = o.camera.height = 32;
    o.transferFunction = spikeTf(0.8, 0.01);
    o.tfRange = std::make_pair(0.0, 1.0);
    o.opacityUnit = 1.0; // the spike's opacity per voxel crossed
    o.ert = 1.0;
    stages::RenderOptions ro = o;
    ro.step = 0.125; // the reference at 1/64 voxel resolves the spike
    const auto ref = stages::renderReference(volume, ro).image;
    CHECK(maxAlpha(ref) > 0.4);
    o.step = 4;
    const auto plain = stages::compareImages(renderWith(volume, o), ref);
    o.preintegrate = true;
    const auto pre = stages::compareImages(renderWith(volume, o), ref);
    o.jitter = true;
    const auto both = stages::compareImages(renderWith(volume, o), ref);
    MESSAGE("step 4, spike 0.02 wide: plain max " << plain.maxAbs / k255 << "/255 (rmse " << plain.rmse / k255
                                                 << "/255); --preintegrate max " << pre.maxAbs / k255 << "/255 (rmse "
                                                 << pre.rmse / k255 << "/255); with --jitter max " << both.maxAbs / k255
                                                 << "/255");
    CHECK(plain.maxAbs > 50 * k255);
    CHECK(pre.maxAbs <= 2 * k255);
    CHECK(both.maxAbs <= 2 * k255);
}

TEST_CASE("--preintegrate and --jitter leave brick seams invisible (brick 8 vs one brick)")
{
    //! Pre-integrated segments read values half a step outside their brick (the apron grows
    //! to cover them); jitter must give every brick the same grid. Perspective, oblique view.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {33, 33, 33});
    for (double step : {0.5, 2.5}) {
        for (int mode = 0; mode < 3; ++mode) {
            CAPTURE(step);
            CAPTURE(mode);
            stages::RenderOptions o;
            o.camera.width = o.camera.height = 48;
            o.camera.azimuth = 33;
            o.camera.elevation = 21;
            o.ert = 1.0;
            o.step = step;
            o.jitter = mode != 1;
            o.preintegrate = mode != 0;
            o.brickSize = 64;
            const auto whole = renderWith(volume, o);
            o.brickSize = 8;
            CHECK(test::maxAbsDiff(renderWith(volume, o), whole) <= 1e-5);
        }
    }
}

TEST_CASE("empty-space skipping changes no pixel with --preintegrate or --jitter")
{
    //! Pre-integrated segments span two values: a brick is transparent only when the table
    //! cells around its value range are, and macrocells are not skipped at all.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::Supernova, {40, 40, 40});
    for (int mode = 0; mode < 2; ++mode) {
        CAPTURE(mode);
        stages::RenderOptions o;
        o.camera.width = o.camera.height = 48;
        o.camera.azimuth = 30;
        o.camera.elevation = 20;
        o.tfRange = std::make_pair(0.35, 1.0); // values below 0.35 are transparent
        o.step = 2;
        o.brickSize = 8;
        o.preintegrate = mode == 0;
        o.jitter = mode == 1;
        pipeline::LocalTransport t;
        const auto skipped = stages::render(volume, o, t);
        CHECK(skipped.stats.bricksEmpty > 0);
        o.skipEmpty = false;
        CHECK(test::maxAbsDiff(renderWith(volume, o), skipped.image) == 0);
    }
}

TEST_CASE("--jitter turns wood-grain bands into noise")
{
    //! A sphere through a surface-like transfer function, step 2, viewed down z: without
    //! jitter every ray starts its grid on the same entry plane, so the sampling phase at the
    //! surface varies slowly and the error forms rings (neighbouring errors correlate); with
    //! jitter the phase is per pixel and the error is noise of about the same size.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::Sphere, {64, 64, 64});
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 96;
    o.camera.parallel = true;
    o.camera.zoom = 1.5;
    o.transferFunction = edgeTf();
    o.ert = 1.0;
    stages::RenderOptions ro = o;
    ro.step = 0.5;
    const auto ref = stages::renderReference(volume, ro).image;
    o.step = 2;
    const auto plainImg = renderWith(volume, o);
    o.jitter = true;
    const auto jitterImg = renderWith(volume, o);
    const auto plain = stages::compareImages(plainImg, ref), jitter = stages::compareImages(jitterImg, ref);
    const double cPlain = neighbourCorrelation(plainImg, ref), cJitter = neighbourCorrelation(jitterImg, ref);
    MESSAGE("step 2: banding (plain) rmse " << plain.rmse / k255 << "/255, max " << plain.maxAbs / k255
                                           << "/255, neighbour correlation " << cPlain << "; noise (--jitter) rmse "
                                           << jitter.rmse / k255 << "/255, max " << jitter.maxAbs / k255
                                           << "/255, neighbour correlation " << cJitter);
    CHECK(cPlain > 0.4);
    CHECK(cJitter < 0.2);
    CHECK(jitter.rmse <= 1.25 * plain.rmse);
    // Deterministic: the same pixel gets the same offset in every frame.
    CHECK(test::maxAbsDiff(renderWith(volume, o), jitterImg) == 0);
}

TEST_CASE("a camera inside the volume renders what lies in front of it")
{
    //! --dolly 10 puts the eye inside the box (perspective: rays start at the eye; parallel:
    //! on the eye plane); bricks around and behind the eye must neither be lost nor doubled.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {33, 33, 33});
    for (bool parallel : {false, true}) {
        CAPTURE(parallel);
        stages::RenderOptions o;
        o.camera.width = o.camera.height = 48;
        o.camera.dolly = 10;
        o.camera.azimuth = 20;
        o.camera.elevation = 10;
        o.camera.parallel = parallel;
        o.ert = 1.0;
        o.step = 0.125; // the step error of the cut face at the eye plane is 7/255 at step 0.5 (parallel)
        const auto ref = stages::renderReference(volume, o).image;
        CHECK(maxAlpha(ref) > 0.1);
        o.brickSize = 8;
        const auto img = renderWith(volume, o);
        const auto e = stages::compareImages(img, ref);
        MESSAGE((parallel ? "parallel" : "perspective") << " eye inside: p99 " << e.p99 / k255 << "/255, max " << e.maxAbs / k255
                                                        << "/255");
        CHECK(e.p99 <= 1 * k255);
        CHECK(e.maxAbs <= 4 * k255);
        o.brickSize = 64;
        CHECK(test::maxAbsDiff(renderWith(volume, o), img) <= 1e-5);
    }
    stages::RenderOptions bad;
    bad.camera.dolly = 0;
    CHECK_THROWS_AS(renderWith(volume, bad), InputError);
}

TEST_CASE("rays grazing brick faces, brick edges and the volume's faces")
{
    //! One pixel per voxel, parallel rays on integer coordinates: along an axis every ray lies
    //! in a brick face (x or y = 8k), rays at x = 8k, y = 8k run along brick edges, and the
    //! outermost rays lie on the volume's faces. Slightly tilted views graze them. Against the
    //! reference (at step 0.25, so that the step error stays small at 45 degrees) the
    //! outermost ring of pixels is left out: rays exactly on the volume's faces hit or miss
    //! depending on the last bit of their origin, in float and in double alike.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {33, 33, 33});
    for (double azimuth : {0.0, 45.0, 1e-4}) {
        for (double elevation : {0.0, 45.0, -1e-4}) {
            CAPTURE(azimuth);
            CAPTURE(elevation);
            stages::RenderOptions o = voxelAlignedOrtho(33);
            o.camera.azimuth = azimuth;
            o.camera.elevation = elevation;
            o.ert = 1.0;
            o.step = 0.25;
            o.brickSize = 32;
            const auto whole = renderWith(volume, o);
            o.brickSize = 8;
            const auto bricked = renderWith(volume, o);
            CHECK(test::maxAbsDiff(bricked, whole) <= 1e-5);
            const auto e = compareInterior(bricked, stages::renderReference(volume, o).image, 1);
            CHECK(e.p99 <= 1 * k255);
            CHECK(e.maxAbs <= 4 * k255);
        }
    }
}

TEST_CASE("views exactly along an axis composite equal-depth fragments in a defined order")
{
    //! Along +-x, +-y, +-z with voxel-aligned parallel rays, fragments of neighbouring bricks
    //! meet at equal depths; their first-segment index orders them, so brick 8 and one brick
    //! agree and repeated frames are bit-identical.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {33, 33, 33});
    const double views[6][2] = {{0, 0}, {180, 0}, {90, 0}, {270, 0}, {0, 90}, {0, -90}};
    for (const auto& v : views) {
        CAPTURE(v[0]);
        CAPTURE(v[1]);
        stages::RenderOptions o = voxelAlignedOrtho(33);
        o.camera.azimuth = v[0];
        o.camera.elevation = v[1];
        o.ert = 1.0;
        o.brickSize = 32;
        const auto whole = renderWith(volume, o);
        o.brickSize = 8;
        const auto bricked = renderWith(volume, o);
        CHECK(test::maxAbsDiff(bricked, whole) <= 1e-5);
        CHECK(test::maxAbsDiff(renderWith(volume, o), bricked) == 0);
        o.ert = 0.95; // termination flags at equal depths: the first in order wins
        CHECK(test::maxAbsDiff(renderWith(volume, o), renderWith(volume, o)) == 0);
    }
}

TEST_CASE("NaN and +-Inf voxels are transparent and counted once")
{
    //! Hostile voxels inside, on brick faces (shared by two bricks' aprons) and on the
    //! volume's corner: the image stays finite, matches the reference (which skips them the
    //! same way), and stats count each bad voxel once whatever the brick size.
    auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {25, 25, 25});
    const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
    volume.at(12, 12, 12) = nan;
    volume.at(8, 5, 9) = inf;   // on the x = 8 brick face
    volume.at(8, 8, 8) = -inf;  // on a brick corner
    volume.at(24, 24, 24) = nan;
    volume.at(3, 20, 16) = inf; // on the z = 16 face
    for (int brick : {8, 16, 64}) { // 16 and 64: macrocell faces inside a brick as well
        CAPTURE(brick);
        stages::RenderOptions o;
        o.camera.width = o.camera.height = 48;
        o.camera.azimuth = 30;
        o.camera.elevation = 20;
        o.ert = 1.0;
        o.brickSize = brick;
        o.skipEmpty = false; // every brick read, so every bad voxel is seen
        pipeline::LocalTransport t;
        const auto r = stages::render(volume, o, t);
        CHECK(allFinite(r.image));
        CHECK(r.stats.nonFiniteVoxels == 5);
        const auto ref = stages::renderReference(volume, o).image;
        CHECK(allFinite(ref));
        const auto e = stages::compareImages(r.image, ref);
        CHECK(e.nonFinite == 0);
        CHECK(e.p99 <= 1 * k255);
        CHECK(e.maxAbs <= 4 * k255);
        o.packets = false; // the AVX2 packets test finiteness as the scalar loop does: same bits
        CHECK(test::maxAbsDiff(renderWith(volume, o), r.image) == 0);
        o.packets = true;
        o.technique = stages::Technique(vx::hd::Mip{});
        CHECK(allFinite(renderWith(volume, o)));
        o.technique = stages::Technique(vx::hd::Dvr{});
        o.preintegrate = true;
        CHECK(allFinite(renderWith(volume, o)));
    }
    // Every voxel NaN: nothing to render, no error.
    const auto allNan = test::MemoryVolume::constant({9, 9, 9}, nan);
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 16;
    o.tfRange = std::make_pair(0.0, 1.0);
    CHECK(maxAlpha(renderWith(allNan, o)) == 0);
}

TEST_CASE("a constant volume composites to the homogeneous-medium value")
{
    //! The value range of a constant volume is widened to value +- 0.5, so the TF is read at
    //! its middle; along z every ray crosses the whole depth, 16 voxels, in units of the
    //! default opacity unit (ParaView's: the diagonal 16 sqrt(3) over the cube root of 16^3 cells).
    const auto volume = test::MemoryVolume::constant({17, 17, 17}, 3.25f);
    stages::RenderOptions o = voxelAlignedOrtho(17);
    o.ert = 1.0;
    o.transferFunction = test::grayRamp();
    const double a = 0.5; // the gray ramp's opacity at the middle
    const double expected = 1.0 - std::pow(1.0 - a, 16.0 / std::sqrt(3.0));
    for (int brick : {4, 64}) {
        for (bool pre : {false, true}) {
            CAPTURE(brick);
            CAPTURE(pre);
            o.brickSize = brick;
            o.preintegrate = pre;
            const auto img = renderWith(volume, o);
            const float* center = &img.rgba[(8 * 17 + 8) * 4];
            CHECK(center[3] == doctest::Approx(expected).epsilon(1e-5));
            CHECK(center[0] == doctest::Approx(0.5 * expected).epsilon(1e-3));
        }
    }
    const auto e = stages::compareImages(renderWith(volume, o), stages::renderReference(volume, o).image);
    CHECK(e.maxAbs <= 1e-3);
}

TEST_CASE("1x1x1 and 2x2x2 volumes")
{
    //! A single voxel has no extent: every ray misses (an empty image, no error). Two voxels
    //! per axis make one cell, one brick whatever --brick says.
    const auto point = test::MemoryVolume::constant({1, 1, 1}, 1.0f);
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 16;
    for (const stages::Technique& mode : test::everyTechnique()) {
        o.technique = mode;
        CHECK(maxAlpha(renderWith(point, o)) == 0);
        CHECK(maxAlpha(stages::renderReference(point, o).image) == 0);
    }
    o.technique = stages::Technique(vx::hd::Dvr{});
    test::MemoryVolume cell({2, 2, 2}, {0, 1, 0.25f, 0.5f, 1, 0, 0.75f, 0.125f});
    o.camera.azimuth = 30;
    o.camera.elevation = 20;
    o.ert = 1.0;
    o.step = 0.125; // one cell from 0 to 1: the step error is 3.5/255 at step 0.5
    const auto ref = stages::renderReference(cell, o).image;
    CHECK(maxAlpha(ref) > 0.05);
    for (int brick : {1, 64}) {
        CAPTURE(brick);
        o.brickSize = brick;
        const auto e = stages::compareImages(renderWith(cell, o), ref);
        CHECK(e.p99 <= 1 * k255);
        CHECK(e.maxAbs <= 4 * k255);
    }
}

TEST_CASE("extreme aspect: 4096 x 4 x 4")
{
    //! A long thin bar seen side-on and end-on (4095 voxels deep along the rays).
    std::vector<float> v(4096 * 16);
    for (std::size_t i = 0; i < v.size(); ++i) { // smooth along the bar, mild across it
        const double x = double(i % 4096), yz = double(i / 4096 % 4 + i / (4096 * 4));
        v[i] = float(0.5 + 0.4 * std::sin(x * 0.01 + 0.3 * yz));
    }
    const test::MemoryVolume bar({4096, 4, 4}, std::move(v));
    const double radius = 0.5 * std::sqrt(4095.0 * 4095.0 + 18.0);
    for (double azimuth : {0.0, 90.0}) {
        CAPTURE(azimuth);
        stages::RenderOptions o;
        o.opacityUnit = 1.0; // a voxel: opaque enough side-on to see the error
        o.ert = 1.0;
        o.camera.azimuth = azimuth;
        if (azimuth == 0) { // side-on, parallel, 4 voxels per pixel: one row of pixels on the bar's axis
            o.camera.parallel = true;
            o.camera.width = 1024;
            o.camera.height = 9;
            o.camera.zoom = radius / (4.5 * 4.0);
            o.step = 0.125; // rays cross 3 voxels: at step 0.5 the step error is 2.7/255 there
        } else { // end-on: 4095 voxels deep
            o.camera.width = 128;
            o.camera.height = 32;
            o.camera.zoom = 300;
        }
        const auto ref = stages::renderReference(bar, o).image;
        CHECK(maxAlpha(ref) > 0.1);
        o.brickSize = 64;
        const auto img = renderWith(bar, o);
        const auto e = stages::compareImages(img, ref);
        MESSAGE("azimuth " << azimuth << ": p99 " << e.p99 / k255 << "/255, max " << e.maxAbs / k255 << "/255");
        CHECK(e.p99 <= 1 * k255);
        CHECK(e.maxAbs <= 4 * k255);
        o.brickSize = 4096;
        CHECK(test::maxAbsDiff(renderWith(bar, o), img) <= 1e-5);
    }
}

TEST_CASE("anisotropic spacing (1, 1, 5)")
{
    //! The step is in units of the smallest spacing and opacity is per world distance: a
    //! stretched volume renders like the reference, bricks or not.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {33, 33, 9});
    for (double azimuth : {0.0, 60.0}) {
        CAPTURE(azimuth);
        stages::RenderOptions o;
        o.camera.width = o.camera.height = 48;
        o.camera.azimuth = azimuth;
        o.camera.elevation = 25;
        o.spacing = storage::Vec3d{1, 1, 5};
        o.ert = 1.0;
        o.step = 0.125; // at step 0.5 the step error at 60 degrees is 3/255 (p99); it converges
        const auto ref = stages::renderReference(volume, o).image;
        CHECK(maxAlpha(ref) > 0.1);
        o.brickSize = 8;
        const auto img = renderWith(volume, o);
        const auto e = stages::compareImages(img, ref);
        MESSAGE("azimuth " << azimuth << ": p99 " << e.p99 / k255 << "/255, max " << e.maxAbs / k255 << "/255");
        CHECK(e.p99 <= 1 * k255);
        CHECK(e.maxAbs <= 4 * k255);
        o.brickSize = 64;
        CHECK(test::maxAbsDiff(renderWith(volume, o), img) <= 1e-5);
    }
}

TEST_CASE("values near the limits of u8, u16 and f32")
{
    //! Raw files of each dtype holding a pattern at the top of their range (f32: also across
    //! the whole range, and within 1e-37 of 0): the TF maps the data's range, so each must
    //! render as the same pattern scaled to [0, 1] in a float volume does. Float arithmetic
    //! on the raw values would overflow (neighbour differences above FLT_MAX) or lose the
    //! table scale (4095 / 1e-37): the renderer rescales by a power of two.
    namespace fs = std::filesystem;
    const fs::path dir = fs::path(VX_TEST_DATA_DIR) / "stability";
    fs::create_directories(dir);
    const std::int64_t n = 17;
    const auto pattern = [&](std::int64_t i) { // 0..1, smooth in x and z
        const std::int64_t x = i % n, z = i / (n * n);
        return 0.5 + 0.5 * std::sin(double(x) * 0.7) * std::cos(double(z) * 0.5);
    };
    struct Case {
        const char* name;
        const char* dtype;
        double lo, hi; ///< the pattern maps onto [lo, hi]
    };
    const Case cases[] = {{"u8", "u8", 200, 255},
                          {"u16", "u16", 65000, 65535},
                          {"f32-top", "f32", double(FLT_MAX) * 0.5, double(FLT_MAX)},
                          {"f32-full", "f32", -double(FLT_MAX), double(FLT_MAX)},
                          {"f32-tiny", "f32", 0, 1e-37}};
    for (const Case& c : cases) {
        CAPTURE(std::string(c.name));
        const fs::path path = dir / (std::string(c.name) + ".raw");
        std::vector<double> stored(std::size_t(n * n * n)); // the values as the file holds them
        {
            std::ofstream f(path, std::ios::binary);
            for (std::int64_t i = 0; i < n * n * n; ++i) {
                const double v = c.lo + (c.hi - c.lo) * pattern(i);
                if (std::string(c.dtype) == "u8") {
                    const auto b = std::uint8_t(std::lround(v));
                    f.write(reinterpret_cast<const char*>(&b), 1);
                    stored[std::size_t(i)] = b;
                } else if (std::string(c.dtype) == "u16") {
                    const auto b = std::uint16_t(std::lround(v));
                    f.write(reinterpret_cast<const char*>(&b), 2);
                    stored[std::size_t(i)] = b;
                } else {
                    const float b = float(std::clamp(v, -double(FLT_MAX), double(FLT_MAX)));
                    f.write(reinterpret_cast<const char*>(&b), 4);
                    stored[std::size_t(i)] = b;
                }
            }
        }
        const double lo = *std::min_element(stored.begin(), stored.end()), hi = *std::max_element(stored.begin(), stored.end());
        std::vector<float> unit(stored.size());
        for (std::size_t i = 0; i < stored.size(); ++i) unit[i] = float((stored[i] - lo) / (hi - lo));
        const test::MemoryVolume expected({n, n, n}, std::move(unit));
        storage::OpenOptions open;
        open.dims = storage::Index3{n, n, n};
        open.dtype = storage::parseDType(c.dtype);
        const auto volume = storage::openVolume(path.string(), open);
        stages::RenderOptions o;
        o.camera.width = o.camera.height = 32;
        o.camera.azimuth = 30;
        o.camera.elevation = 20;
        o.ert = 1.0;
        o.brickSize = 8;
        for (const stages::Technique& mode : test::everyTechnique()) {
            o.technique = mode;
            // Iso values are data values: the file's are the [0, 1] volume's mapped onto [lo, hi].
            stages::RenderOptions inData = o;
            if (auto* iso = std::get_if<hd::Iso>(&inData.technique))
                for (int k = 0; k < iso->count; ++k) iso->values[k] = float(lo + (hi - lo) * double(iso->values[k]));
            const auto img = renderWith(*volume, inData);
            CHECK(allFinite(img));
            CHECK(maxAlpha(img) > 0.1);
            const double d = test::maxAbsDiff(img, renderWith(expected, o));
            MESSAGE(std::string(c.name) << " " << std::string(stages::techniqueName(mode)) << ": max difference to the [0, 1] volume "
                                        << d / k255 << "/255");
            CHECK(d <= 0.05 * k255);
            const auto e = stages::compareImages(img, stages::renderReference(*volume, inData).image);
            CHECK(e.nonFinite == 0);
        }
    }
}

TEST_CASE("early termination: the error of --ert t stays below 1 - t in alpha and color")
{
    //! Against the same renderer without termination (the reference differs by the step
    //! error too): what is dropped lies behind a fragment of opacity >= t, or, with
    //! --ert-scope ray, behind fragments whose opacity together is >= t.
    for (auto kind : {storage::SyntheticKind::MarschnerLobb, storage::SyntheticKind::Shells, storage::SyntheticKind::Supernova}) {
        const auto volume = test::MemoryVolume::synthetic(kind, {40, 40, 40});
        for (bool perRay : {false, true})
        for (int brick : {8, 64}) {
            stages::RenderOptions o;
            o.camera.width = o.camera.height = 48;
            o.camera.azimuth = 25;
            o.camera.elevation = 15;
            o.transferFunction = test::grayRamp();
            o.opacityUnit = 0.25; // dense enough that rays terminate
            o.brickSize = brick;
            o.ert = 1.0;
            o.ertPerRay = perRay;
            const auto exact = renderWith(volume, o);
            for (double t : {0.9, 0.99, 0.998}) {
                CAPTURE(int(kind));
                CAPTURE(perRay);
                CAPTURE(brick);
                CAPTURE(t);
                o.ert = t;
                const auto img = renderWith(volume, o);
                double worstAlpha = 0, worst = 0;
                for (std::size_t i = 0; i < img.rgba.size(); ++i) {
                    const double d = std::abs(double(img.rgba[i]) - double(exact.rgba[i]));
                    worst = std::max(worst, d);
                    if (i % 4 == 3) worstAlpha = std::max(worstAlpha, d);
                }
                CHECK(worstAlpha < 1.0 - t);
                CHECK(worst < 1.0 - t);
            }
        }
    }
}

TEST_CASE("--ert-scope ray: rays stop on the opacity of the bricks in front too")
{
    //! Per fragment, a ray through bricks of 8 must reach ert inside one brick; counting the
    //! bricks in front, it stops where a ray through one brick would. Without termination the
    //! scope changes nothing; a homogeneous medium stays within 1 - ert of exact.
    const auto volume = test::MemoryVolume::constant({65, 65, 65}, 1.0f);
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 40;
    o.camera.parallel = true;
    o.transferFunction = test::constantTf(1.0, 0.5, 0.25, 0.05); // 0.9 after about 45 voxels
    o.opacityUnit = 1.0; // (per voxel)
    o.tfRange = std::make_pair(0.0, 2.0);
    o.brickSize = 8;
    // One thread: bricks in visibility order, each mostly finished before the next (the most carry).
    const tbb::global_control oneThread(tbb::global_control::max_allowed_parallelism, 1);
    const auto stats = [&](double ert, bool perRay) {
        o.ert = ert;
        o.ertPerRay = perRay;
        pipeline::LocalTransport transport;
        return stages::render(volume, o, transport);
    };
    const auto exact = stats(1.0, false);
    const auto exactRay = stats(1.0, true);
    CHECK(maxAbsDiff(exactRay.image, exact.image) == 0);
    CHECK(exactRay.stats.samples == exact.stats.samples);
    const auto fragment = stats(0.9, false), ray = stats(0.9, true);
    CHECK(maxAbsDiff(fragment.image, exact.image) < 0.1);
    CHECK(maxAbsDiff(ray.image, exact.image) < 0.1);
    // Per fragment no 8-voxel segment reaches 0.9 (about 45 voxels needed): nothing stops.
    CHECK(fragment.stats.samples == exact.stats.samples);
    // Per ray, everything past the ~45th voxel is left: about 45 of the 64 voxels taken.
    CHECK(double(ray.stats.samples) < 0.8 * double(exact.stats.samples));
    CHECK(double(ray.stats.samples) > 0.6 * double(exact.stats.samples));
    CHECK(ray.stats.bricksOccluded > 0);
}
