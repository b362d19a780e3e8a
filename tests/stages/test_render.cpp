#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "memory_volume.hpp"
#include "render_helpers.hpp"
#include "pipeline/transport.hpp"
#include "stages/dvr_packet.hpp"
#include "stages/render.hpp"

using namespace vx;

using test::constantTf;
using test::grayRamp;
using test::maxAbsDiff;
using test::renderWith;

TEST_CASE("a homogeneous medium composites exactly for any step")
{
    //! Partial end segments weighted by their true length make 1 - (1 - a)^(L / unit) exact.
    test::checkHomogeneousMedium([](const storage::VolumeSource& v, const stages::RenderOptions& o) { return renderWith(v, o); }, 1e-5);
}

TEST_CASE("brick size does not change the image")
{
    //! Global sample grid + half-open ownership: bricks of 16, 32, 64 and one brick agree within 1e-5.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {97, 97, 97});
    for (auto mode : {stages::RenderMode::Dvr, stages::RenderMode::Mip}) {
        stages::RenderOptions o;
        o.mode = mode;
        o.camera.width = 96;
        o.camera.height = 96;
        o.camera.azimuth = 31;
        o.camera.elevation = 23;
        o.ert = 1.0;
        o.transferFunction = grayRamp();
        o.opacityUnit = 4.0;
        o.brickSize = 4096;
        const auto reference = renderWith(volume, o);
        double coverage = 0;
        for (std::size_t i = 3; i < reference.rgba.size(); i += 4) coverage += reference.rgba[i] > 0;
        CHECK(coverage > 2000);
        for (int brick : {16, 32, 64}) {
            CAPTURE(brick);
            o.brickSize = brick;
            CHECK(maxAbsDiff(renderWith(volume, o), reference) <= 1e-5);
        }
    }
}

TEST_CASE("MIP of a constant volume is that constant on every covered pixel")
{
    //! MIP maps the maximum through the transfer function; gray over [0, 1] shows the value itself.
    const auto volume = test::MemoryVolume::constant({9, 9, 9}, 0.7f);
    stages::RenderOptions o;
    o.mode = stages::RenderMode::Mip;
    o.camera.width = o.camera.height = 31;
    o.camera.azimuth = 20;
    o.transferFunction = grayRamp();
    o.tfRange = std::make_pair(0.0, 1.0);
    const auto img = renderWith(volume, o);
    int covered = 0;
    for (std::size_t i = 0; i < img.rgba.size(); i += 4) {
        if (img.rgba[i + 3] == 0) continue;
        ++covered;
        CHECK(std::abs(img.rgba[i] - 0.7f) < 1e-5);
        CHECK(img.rgba[i + 3] == 1.0f);
    }
    CHECK(covered > 100);
}

TEST_CASE("MIP finds a single bright voxel on an axis-aligned ray through it")
{
    //! MIP samples the segment boundaries, so a voxel a whole number of steps from the entry face is hit exactly.
    for (double step : {0.5, 1.0}) {
        auto volume = test::MemoryVolume::constant({9, 9, 9}, 0.0f);
        volume.at(4, 4, 4) = 0.9f;
        stages::RenderOptions o;
        o.mode = stages::RenderMode::Mip;
        o.camera.width = o.camera.height = 9;
        o.camera.parallel = true;
        o.transferFunction = grayRamp();
        o.tfRange = std::make_pair(0.0, 1.0);
        o.step = step;
        o.brickSize = 3;
        const auto img = renderWith(volume, o);
        const float* center = &img.rgba[std::size_t(4 * (4 * 9 + 4))];
        CHECK(std::abs(center[0] - 0.9f) < 1e-5);
    }
}

TEST_CASE("early ray termination costs less than 1 - ert in every channel")
{
    //! --ert may only stop work whose contribution is provably below the threshold.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {65, 65, 65});
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 64;
    o.camera.azimuth = 40;
    o.camera.elevation = 15;
    o.brickSize = 16;
    o.ert = 1.0;
    const auto exact = renderWith(volume, o);
    for (double ert : {0.9, 0.998}) {
        o.ert = ert;
        CHECK(maxAbsDiff(renderWith(volume, o), exact) < 1.0 - ert);
    }
}

TEST_CASE("bad render options are rejected with a one-line input error")
{
    //! Zero sizes, non-positive steps and inverted ranges never reach the pipeline.
    const auto volume = test::MemoryVolume::constant({4, 4, 4}, 1.0f);
    auto bad = [&](auto&& edit) {
        stages::RenderOptions o;
        edit(o);
        pipeline::LocalTransport t;
        CHECK_THROWS_AS(stages::render(volume, o, t), InputError);
    };
    bad([](stages::RenderOptions& o) { o.camera.width = 0; });
    bad([](stages::RenderOptions& o) { o.step = 0; });
    bad([](stages::RenderOptions& o) { o.step = -1; });
    bad([](stages::RenderOptions& o) { o.ert = 0; });
    bad([](stages::RenderOptions& o) { o.brickSize = 0; });
    bad([](stages::RenderOptions& o) { o.tfRange = std::make_pair(1.0, 0.0); });
    bad([](stages::RenderOptions& o) { o.spacing = storage::Vec3d{1, 0, 1}; });
}

TEST_CASE("early termination does not make the image depend on timing")
{
    //! Fragments behind a terminated one are dropped by the reducer, cast or not: repeated frames are identical.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {65, 65, 65});
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 80;
    o.camera.azimuth = 10;
    o.brickSize = 8;
    o.slots = 16;
    const auto first = renderWith(volume, o);
    for (int i = 0; i < 3; ++i) CHECK(maxAbsDiff(renderWith(volume, o), first) == 0.0);
}

TEST_CASE("empty-space skipping changes no pixel")
{
    //! Bricks and macrocells whose values map to zero opacity add exactly nothing, so skipping them is exact.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::Supernova, {97, 97, 97});
    stages::TransferFunction tf = grayRamp();
    tf.opacity = {{0, 0}, {0.3, 0}, {1, 1}}; // values below 0.3 are transparent
    for (int brick : {16, 64}) {
        stages::RenderOptions o;
        o.camera.width = o.camera.height = 72;
        o.camera.azimuth = 25;
        o.camera.elevation = 35;
        o.transferFunction = tf;
        o.tfRange = std::make_pair(0.0, 1.0);
        o.brickSize = brick;
        o.skipEmpty = false;
        const auto all = renderWith(volume, o);
        o.skipEmpty = true;
        pipeline::LocalTransport t;
        const auto skipped = stages::render(volume, o, t);
        CHECK(maxAbsDiff(skipped.image, all) == 0.0);
        if (brick == 16) CHECK(skipped.stats.bricksEmpty > 0);
    }
}

TEST_CASE("eight- and sixteen-lane packets give the scalar loop's image bit for bit")
{
    //! The AVX2 and AVX-512 packet loops repeat hd::marchDvr's arithmetic lane by lane: same
    //! bits, with skipping, early termination and (sixteen lanes) lanes that take new rays.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::Supernova, {81, 81, 81});
    stages::TransferFunction tf = grayRamp();
    tf.opacity = {{0, 0}, {0.2, 0}, {1, 1}};
    const int widest = stages::setPacketLanes(16);
    for (const auto& [ert, lanes] : {std::pair{1.0, 8}, std::pair{0.95, 8}, std::pair{1.0, 16}, std::pair{0.95, 16}}) {
        if (stages::setPacketLanes(lanes) != lanes) continue; // no AVX-512 here
        CAPTURE(ert);
        CAPTURE(lanes);
        stages::RenderOptions o;
        o.camera.width = 70;
        o.camera.height = 61;
        o.camera.azimuth = 17;
        o.camera.elevation = -28;
        o.transferFunction = tf;
        o.tfRange = std::make_pair(0.0, 1.0);
        o.opacityUnit = 2.0;
        o.brickSize = 32;
        o.ert = ert;
        o.packets = false;
        const auto scalar = renderWith(volume, o);
        o.packets = true;
        CHECK(maxAbsDiff(renderWith(volume, o), scalar) == 0.0);
    }
    stages::setPacketLanes(widest);
    MESSAGE("widest packet: " << widest << " lanes");
}

TEST_CASE("a recycled frame image gives the same next frame as a fresh one")
{
    //! Renderer::recycle hands the last image back to be filled again: nothing of the old frame
    //! may show through (MIP and DVR leave uncovered pixels untouched, so the image is cleared).
    const auto volume = test::MemoryVolume::constant({9, 9, 9}, 0.7f);
    for (const auto mode : {stages::RenderMode::Dvr, stages::RenderMode::Mip}) {
        CAPTURE(int(mode));
        stages::RenderOptions o;
        o.mode = mode;
        o.camera.width = o.camera.height = 29;
        o.transferFunction = grayRamp();
        o.tfRange = std::make_pair(0.0, 1.0);
        o.brickSize = 4;
        pipeline::LocalTransport t;
        stages::Renderer fresh(volume, o, t), reused(volume, o, t);
        stages::CameraOptions near = o.camera, far = o.camera;
        near.zoom = 3; // covers every pixel: the image to recycle is full
        far.azimuth = 40;
        far.zoom = 0.5;
        stages::RenderResult first = reused.render(near);
        REQUIRE(std::count(first.image.rgba.begin(), first.image.rgba.end(), 0.0f) == 0);
        reused.recycle(std::move(first.image));
        const stages::ImageRGBA again = reused.render(far).image;
        const stages::ImageRGBA expected = fresh.render(far).image;
        CHECK(std::count(expected.rgba.begin(), expected.rgba.end(), 0.0f) > 0);
        CHECK(maxAbsDiff(again, expected) == 0.0);
    }
}
