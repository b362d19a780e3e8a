// The CUDA backend against the CPU backend and against itself. Label `gpu`: without a
// device (or in a build without CUDA) the executable reports skipped (exit 77), not passed.
#define DOCTEST_CONFIG_IMPLEMENT
#define DOCTEST_CONFIG_NO_POSIX_SIGNALS // our handler prints a backtrace (the GPU machine has no gdb)
#include <doctest/doctest.h>

#include <csignal>
#include <execinfo.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>

#include "gpu/device.hpp"
#include "pipeline/transport.hpp"
#include "stages/camera.hpp"
#include "stages/reference.hpp"
#include "stages/render.hpp"
#include "../stages/memory_volume.hpp"
#include "../stages/render_helpers.hpp"

using namespace vx;
using test::constantTf;
using test::grayRamp;
using test::maxAbsDiff;

namespace {

stages::RenderOptions cuda(stages::RenderOptions o, stages::RenderOptions::ReduceOn reduce = stages::RenderOptions::ReduceOn::Gpu)
{
    o.backend = stages::RenderOptions::Backend::Cuda;
    o.reduceOn = reduce;
    return o;
}

stages::RenderOptions oblique(const stages::Technique& mode)
{
    stages::RenderOptions o;
    o.technique = mode;
    o.camera.width = 96;
    o.camera.height = 96;
    o.camera.azimuth = 31;
    o.camera.elevation = 23;
    o.ert = 1.0;
    o.transferFunction = grayRamp();
    o.opacityUnit = 4.0;
    return o;
}

double coverage(const stages::ImageRGBA& img)
{
    double c = 0;
    for (std::size_t i = 3; i < img.rgba.size(); i += 4) c += img.rgba[i] > 0;
    return c;
}

} // namespace

TEST_CASE("CUDA images match the CPU backend on the brick-invariance scenes")
{
    //! Same sample grid and ownership; the texture unit's 8-bit interpolation weights (and
    //! positions snapped to 1/256 voxel) are the only difference: within 2e-3 in every
    //! pixel. Shading takes six more filtered samples a lit sample for its gradient, whose
    //! rounding the normal carries into the color: within 5e-3, 2e-3 at the 99th percentile.
    //! Isosurfaces decide crossings and place and light surfaces with the exact interpolant
    //! wherever the filtered sample is too close to a value to tell (hd::Iso): only float
    //! rounding can still flip a ray that grazes a value, so at most 0.1% of the covered
    //! pixels differ by more than 2e-3 (such a flip moves a whole surface into or out of one).
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {97, 97, 97});
    for (const stages::Technique& mode : test::everyTechnique())
        for (int brick : {16, 32, 64, 4096}) {
            CAPTURE(std::string(stages::techniqueName(mode)));
            CAPTURE(brick);
            stages::RenderOptions o = oblique(mode);
            o.brickSize = brick;
            const auto cpu = test::renderWith(volume, o);
            const int covered = coverage(cpu);
            REQUIRE(covered > 2000);
            for (auto reduce : {stages::RenderOptions::ReduceOn::Gpu, stages::RenderOptions::ReduceOn::Cpu}) {
                const auto gpu = test::renderWith(volume, cuda(o, reduce));
                const double d = maxAbsDiff(gpu, cpu);
                const auto e = stages::compareImages(gpu, cpu);
                int far = 0; // pixels off by more than 2e-3 in some channel
                for (std::size_t p = 0; p < cpu.rgba.size(); p += 4)
                    for (std::size_t c = 0; c < 4; ++c)
                        if (std::abs(gpu.rgba[p + c] - cpu.rgba[p + c]) > 2e-3) {
                            ++far;
                            break;
                        }
                MESSAGE("mode " << std::string(stages::techniqueName(mode)) << " brick " << brick << " reduce " << int(reduce)
                                << ": max |cuda - cpu| = " << d << ", p99 " << e.p99 << ", " << far << " of " << covered
                                << " covered pixels off by more than 2e-3");
                if (std::holds_alternative<vx::hd::Iso>(mode)) {
                    CHECK(far <= covered / 1000);
                    CHECK(e.p99 <= 1e-5);
                } else if (std::holds_alternative<vx::hd::ShadedDvr>(mode)) {
                    CHECK(d <= 5e-3);
                    CHECK(e.p99 <= 2e-3);
                } else {
                    CHECK(d <= 2e-3);
                }
            }
        }
}

TEST_CASE("brick size does not change the CUDA image")
{
    //! Global sample grid + half-open ownership hold on the device: within 1e-4 of one brick.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {97, 97, 97});
    for (const stages::Technique& mode : test::everyTechnique()) {
        stages::RenderOptions o = cuda(oblique(mode));
        o.brickSize = 4096;
        const auto one = test::renderWith(volume, o);
        for (int brick : {8, 16, 32, 64}) {
            CAPTURE(brick);
            o.brickSize = brick;
            CHECK(maxAbsDiff(test::renderWith(volume, o), one) <= 1e-4);
        }
    }
}

TEST_CASE("a homogeneous medium composites exactly on the GPU for any step")
{
    //! 1 - (1 - a)^(L / unit) within 1e-4 whatever the step and brick size.
    test::checkHomogeneousMedium(
        [](const storage::VolumeSource& v, const stages::RenderOptions& o) { return test::renderWith(v, cuda(o)); }, 1e-4);
}

TEST_CASE("resident bricks: later frames upload nothing and repeat the image")
{
    //! The GPU atlas is an LRU cache across frames; a frame from it equals the first.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::Supernova, {80, 72, 64});
    stages::RenderOptions o = cuda(oblique(stages::Technique(vx::hd::Dvr{})));
    o.brickSize = 16;
    o.ert = 0.99;
    pipeline::LocalTransport t;
    stages::Renderer r(volume, o, t);
    const auto first = r.render(o.camera);
    CHECK(first.stats.bricksUploaded > 0);
    CHECK(first.stats.backend == "cuda");
    const auto second = r.render(o.camera);
    CHECK(second.stats.bricksUploaded == 0);
    CHECK(second.stats.bricksResident == second.stats.bricksCast);
    CHECK(maxAbsDiff(first.image, second.image) == 0.0);
}

TEST_CASE("a GPU memory budget smaller than the volume streams bricks through the atlas")
{
    //! Eviction within a frame (pins keep in-flight bricks) gives the same image as a roomy atlas.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {97, 97, 97});
    stages::RenderOptions o = cuda(oblique(stages::Technique(vx::hd::Dvr{})));
    o.brickSize = 8; // 1728 bricks of 10^3 texels (4 KB each)
    const auto roomy = test::renderWith(volume, o);
    o.gpuMemoryBytes = std::size_t(1) << 20; // about 190 slots
    pipeline::LocalTransport t;
    stages::Renderer r(volume, o, t);
    const auto tight = r.render(o.camera);
    CHECK(maxAbsDiff(tight.image, roomy) <= 1e-6);
    const auto again = r.render(o.camera);
    CHECK(again.stats.bricksUploaded > 0); // did not fit: streamed again
    CHECK(maxAbsDiff(again.image, roomy) <= 1e-6);
}

TEST_CASE("early termination and empty-space skipping on the GPU change no more than on the CPU")
{
    //! ert 0.99 stays within 1 - ert of ert 1; skipping changes nothing.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::Supernova, {80, 72, 64});
    stages::RenderOptions o = cuda(oblique(stages::Technique(vx::hd::Dvr{})));
    o.transferFunction = stages::loadTransferFunction("cool-warm");
    o.opacityUnit.reset();
    o.brickSize = 16;
    const auto full = test::renderWith(volume, o);
    o.skipEmpty = false;
    CHECK(maxAbsDiff(test::renderWith(volume, o), full) <= 1e-6);
    o.skipEmpty = true;
    o.ert = 0.99;
    CHECK(maxAbsDiff(test::renderWith(volume, o), full) <= 0.01 + 1e-5);
}

TEST_CASE("--jitter and --preintegrate on the GPU match the CPU backend")
{
    //! Same hd functions (jitteredGrid, marchDvrPreintegrated) in the kernel: within the texture unit's rounding.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {97, 97, 97});
    for (int variant = 0; variant < 3; ++variant) {
        CAPTURE(variant);
        stages::RenderOptions o = oblique(stages::Technique(vx::hd::Dvr{}));
        o.step = 2.0;
        o.brickSize = 32;
        o.jitter = variant != 1;
        o.preintegrate = variant != 0;
        const auto cpu = test::renderWith(volume, o);
        const double d = maxAbsDiff(test::renderWith(volume, cuda(o)), cpu);
        MESSAGE("jitter " << o.jitter << " preintegrate " << o.preintegrate << ": max |cuda - cpu| = " << d);
        CHECK(d <= 2e-3);
    }
}

TEST_CASE("occlusion culling on the GPU leaves bricks behind stopped rays unread and changes no pixel")
{
    //! The device's stop distances come back with each uploading batch; bricks behind them are never read.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {97, 97, 97});
    stages::RenderOptions o = oblique(stages::Technique(vx::hd::Dvr{}));
    o.opacityUnit = 1.0; // the voxel spacing: opaque, rays stop within the first bricks
    o.ert = 0.998;
    o.brickSize = 16;
    o.slots = 2; // batches wait for earlier ones, whose snapshots have then landed
    const auto cpu = test::renderWith(volume, o);
    for (auto reduce : {stages::RenderOptions::ReduceOn::Gpu, stages::RenderOptions::ReduceOn::Cpu}) {
        CAPTURE(int(reduce));
        stages::RenderOptions c = cuda(o, reduce);
        pipeline::LocalTransport t;
        const auto culled = stages::render(volume, c, t);
        MESSAGE("reduce " << int(reduce) << ": " << culled.stats.bricksOccluded << " of " << culled.stats.bricksTotal
                          << " bricks occluded, " << culled.stats.bricksRead << " read");
        // Some of the opaque 6^3 grid's hidden bricks (14 of 216 on an H100 with two slots:
        // a batch is loaded while the one before it is still on the device)
        CHECK(culled.stats.bricksOccluded > 0);
        CHECK(culled.stats.bricksRead + culled.stats.bricksOccluded <= culled.stats.bricksTotal);
        c.skipEmpty = false; // no skipping, no culling: every brick read and cast
        const auto all = stages::render(volume, c, t);
        CHECK(all.stats.bricksOccluded == 0);
        CHECK(maxAbsDiff(culled.image, all.image) <= 1e-6);
        // Each backend drops less than 1 - ert behind its stopped fragments: 2 (1 - ert) apart
        CHECK(maxAbsDiff(culled.image, cpu) <= 2 * (1 - o.ert) + 1e-5);
    }
}

int main(int argc, char** argv)
{
    std::string why;
    if (!gpu::builtWithCuda() || gpu::cudaDevices(&why).empty()) {
        std::printf("test_gpu: SKIPPED: no CUDA device (%s)\n", why.empty() ? "built without CUDA" : why.c_str());
        return 77; // CTest SKIP_RETURN_CODE
    }
    // A crash prints the frames (binary+offset: addr2line -e test_gpu on the build machine).
    const auto onCrash = [](int sig) {
        void* frames[64];
        const int n = backtrace(frames, 64);
        const char msg[] = "test_gpu: fatal signal, backtrace:\n";
        (void)!write(2, msg, sizeof msg - 1);
        backtrace_symbols_fd(frames, n, 2);
        std::signal(sig, SIG_DFL);
        std::raise(sig);
    };
    std::signal(SIGSEGV, onCrash);
    std::signal(SIGABRT, onCrash);
    std::signal(SIGBUS, onCrash);
    doctest::Context context(argc, argv);
    return context.run();
}

TEST_CASE("a CUDA renderer gives frames of other sizes than its own what fresh renderers of those sizes give")
{
    //! Its per-pixel buffers, partition and job are made for its own size; frames of another
    //! size (the same pixel count transposed included) make new ones.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {40, 36, 32});
    using R = stages::RenderOptions::ReduceOn;
    for (const stages::Technique& mode : test::everyTechnique())
        for (const R reduce : {R::Gpu, R::Cpu}) {
            CAPTURE(std::string(stages::techniqueName(mode)));
            CAPTURE(int(reduce));
            stages::RenderOptions o = cuda(oblique(mode), reduce);
            o.camera.width = 64;
            o.camera.height = 40;
            o.brickSize = 16;
            pipeline::LocalTransport t;
            stages::Renderer reused(volume, o, t);
            for (const auto& [w, h] : {std::pair{64, 40}, {40, 64}, {64, 40}, {96, 96}}) {
                CAPTURE(w);
                CAPTURE(h);
                stages::RenderOptions own = o;
                own.camera.width = w;
                own.camera.height = h;
                stages::Renderer fresh(volume, own, t);
                const stages::ImageRGBA a = reused.render(own.camera).image, b = fresh.render(own.camera).image;
                REQUIRE(a.width == w);
                REQUIRE(a.height == h);
                CHECK(maxAbsDiff(a, b) == 0.0);
            }
        }
}
