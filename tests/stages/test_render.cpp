#include <doctest/doctest.h>

#include <algorithm>
#include <limits>
#include <atomic>
#include <array>
#include <cmath>
#include <utility>
#include <vector>

#include <tbb/global_control.h>
#include <tbb/info.h>

#include "memory_volume.hpp"
#include "render_helpers.hpp"
#include "pipeline/transport.hpp"
#include "stages/cpu/dvr_packet.hpp"
#include "stages/macrocells.hpp"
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
    for (const stages::Technique& mode : test::everyTechnique()) {
        stages::RenderOptions o;
        o.technique = mode;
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
    o.technique = stages::Technique(vx::hd::Mip{});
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

TEST_CASE("average intensity projection is each ray's mean value, NaN voxels left out")
{
    //! A field linear in x and z seen down z in a parallel view: the length-weighted mean along
    //! a ray is the field at mid depth (midpoint sampling and trilinear interpolation are exact
    //! for linear fields), shown by a gray TF over [0, 1] as the pixel's gray, opaque. A z
    //! range of NaN voxels is left out of the mean with its length, on any brick size.
    const storage::Index3 dims{24, 20, 17};
    const auto field = [](double x, double z) { return 0.1 + 0.015 * x + 0.02 * z; };
    std::vector<float> values(std::size_t(dims[0] * dims[1] * dims[2]));
    for (std::int64_t z = 0; z < dims[2]; ++z)
        for (std::int64_t y = 0; y < dims[1]; ++y)
            for (std::int64_t x = 0; x < dims[0]; ++x) values[std::size_t((z * dims[1] + y) * dims[0] + x)] = float(field(double(x), double(z)));
    test::MemoryVolume clean(dims, values);
    // z in [10, 16]: NaN; the cells touching them ([9, 16]) interpolate NaN, so the mean runs
    // over z in [0, 9] (the NaN side's own samples excluded).
    for (std::int64_t z = 10; z < dims[2]; ++z)
        for (std::int64_t i = 0; i < dims[0] * dims[1]; ++i) values[std::size_t(z * dims[0] * dims[1] + i)] = NAN;
    test::MemoryVolume holed(dims, values);
    stages::RenderOptions o;
    o.technique = hd::Average{};
    o.camera.width = 60;
    o.camera.height = 50;
    o.camera.parallel = true;
    o.transferFunction = grayRamp();
    o.tfRange = std::make_pair(0.0, 1.0);
    o.step = 0.5;
    const stages::Bounds bounds{{0, 0, 0}, {23, 19, 16}};
    const auto g = stages::Camera(bounds, o.camera).rayGen<double>();
    for (const bool nan : {false, true})
        for (int brick : {8, 64}) {
            CAPTURE(nan);
            CAPTURE(brick);
            o.brickSize = brick;
            const auto img = renderWith(nan ? holed : clean, o);
            int checked = 0;
            for (int y = 0; y < o.camera.height; ++y)
                for (int x = 0; x < o.camera.width; ++x) {
                    hd::Vec3d org, dir;
                    g.ray(x, y, org, dir);
                    if (!(org.x > 0.01 && org.x < 22.99 && org.y > 0.01 && org.y < 18.99)) continue;
                    const float* p = &img.rgba[std::size_t(4 * (y * o.camera.width + x))];
                    // (the grid's samples in the last NaN-free cell [8, 9] cut the mean's span
                    // at a sample boundary: at most half a step past 9)
                    const double expected = nan ? field(org.x, 4.5) : field(org.x, 8.0);
                    CHECK(p[3] == 1.0f);
                    CHECK(std::abs(p[0] - expected) < (nan ? 0.02 * 0.25 + 1e-5 : 1e-5));
                    ++checked;
                }
            CHECK(checked > 800);
        }
}

TEST_CASE("MIP finds a single bright voxel on an axis-aligned ray through it")
{
    //! MIP samples the segment boundaries, so a voxel a whole number of steps from the entry face is hit exactly.
    for (double step : {0.5, 1.0}) {
        auto volume = test::MemoryVolume::constant({9, 9, 9}, 0.0f);
        volume.at(4, 4, 4) = 0.9f;
        stages::RenderOptions o;
        o.technique = stages::Technique(vx::hd::Mip{});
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
    //! Fragments behind a terminated one are dropped by the reducer, cast or not. How many get
    //! cast depends on the schedule: one thread casts bricks strictly front to back, so bricks
    //! behind terminated rays are skipped; with more threads and slots a brick behind is cast
    //! while the one in front is still open. Every run gives the serial image bit for bit.
    // A column of single bricks seen down its axis, each brick's footprint the whole image:
    // bricks in flight together lie behind one another. Whether a run casts behind a
    // terminated ray is up to the machine's timing, so each schedule runs 32 times.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {9, 9, 129});
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 80;
    o.camera.parallel = true;
    o.camera.zoom = 12;
    o.brickSize = 8;
    o.transferFunction = constantTf(0.9, 0.6, 0.3, 0.8); // a ray terminates in the first brick
    o.opacityUnit = 1.0; // (0.8 per voxel)
    pipeline::LocalTransport t;
    const auto render = [&](int threads, std::size_t slots) {
        CAPTURE(threads);
        CAPTURE(slots);
        tbb::global_control limit(tbb::global_control::max_allowed_parallelism, std::size_t(threads));
        o.slots = slots;
        return stages::render(volume, o, t);
    };
    const auto serial = render(1, 1);
    // Termination must have happened for the schedule to matter: most samples were not taken.
    o.ert = 1;
    const std::int64_t all = render(1, 1).stats.samples;
    o.ert = 0.998;
    REQUIRE(serial.stats.samples * 4 < all);
    const int cores = std::max(2, tbb::info::default_concurrency());
    for (int round = 0; round < 32; ++round)
        for (const auto& [threads, slots] : {std::pair{1, std::size_t(64)}, std::pair{cores, std::size_t(2)},
                                             std::pair{cores, std::size_t(16)}, std::pair{cores, std::size_t(256)}})
            CHECK(maxAbsDiff(render(threads, slots).image, serial.image) == 0.0);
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

TEST_CASE("cutting a brick to its occupied macrocells changes no pixel")
{
    //! clippedBox casts only the part of a brick between its occupied macrocells' faces, over
    //! that part's own footprint (cutToOccupied). Bright
    //! voxels one voxel inside such faces (cells cover 8c..8c+8) put opacity right at the cut:
    //! a box cut one voxel short on either side drops pixels of them, so the image would differ
    //! from the one without skipping (and without cutting).
    const storage::Index3 dims{65, 65, 65};
    std::vector<float> values(std::size_t(dims[0] * dims[1] * dims[2]), 0.0f);
    const auto set = [&](int x, int y, int z) { values[(std::size_t(z) * 65 + std::size_t(y)) * 65 + std::size_t(x)] = 1.0f; };
    set(9, 9, 9), set(15, 15, 15), set(9, 15, 12);          // brick (0, 0, 0) of 32: cells 1..1, box 8..16
    set(41, 50, 36), set(47, 46, 39), set(44, 41, 47);      // brick (1, 1, 1): cells 1..1
    set(57, 9, 49), set(63, 12, 55);                        // cells 3..3 x 1..1 x 2..2
    const test::MemoryVolume volume(dims, values);
    stages::TransferFunction tf = grayRamp();
    tf.opacity = {{0, 0}, {1, 1}}; // any value above 0 has opacity
    struct View {
        double azimuth, elevation;
        bool ortho;
        bool stretched; // anisotropic spacing and an origin: the cut part's footprint in world space
    };
    for (const View v : {View{0, 0, true, false}, View{90, 0, true, false}, View{0, 90, true, false}, View{27, 31, false, false},
                         View{-40, 12, false, false}, View{35, -20, false, true}}) {
        for (bool packets : {true, false}) {
            CAPTURE(v.azimuth);
            CAPTURE(v.elevation);
            CAPTURE(v.stretched);
            CAPTURE(packets);
            stages::RenderOptions o;
            if (v.stretched) {
                o.spacing = storage::Vec3d{1.0, 0.5, 2.0};
                o.origin = storage::Vec3d{-10.0, 3.0, 7.5};
            }
            o.camera.width = o.camera.height = 160;
            o.camera.azimuth = v.azimuth;
            o.camera.elevation = v.elevation;
            o.camera.parallel = v.ortho;
            o.transferFunction = tf;
            o.tfRange = std::make_pair(0.0, 1.0);
            o.brickSize = 32;
            o.step = 0.25;
            o.packets = packets;
            o.skipEmpty = false;
            const auto all = renderWith(volume, o);
            o.skipEmpty = true;
            const auto cut = renderWith(volume, o);
            CHECK(maxAbsDiff(cut, all) == 0.0);
            double covered = 0;
            for (std::size_t i = 3; i < all.rgba.size(); i += 4) covered += all.rgba[i] > 0;
            CHECK(covered > 50); // the bright voxels are in view
        }
    }
}

TEST_CASE("macrocell reach is the chessboard distance to the nearest cell of the other kind")
{
    //! The 16-lane loop goes on to the faces of the cube of cells within reach - 1 before it
    //! looks again: a reach one too long skips samples of non-empty cells (the packet test
    //! below fails then). Two chamfer passes against the definition, on grids of other shapes.
    std::uint32_t seed = 7;
    int longest = 0;
    const auto random = [&] { return seed = seed * 1664525u + 1013904223u; };
    for (const auto& [nx, ny, nz, fill] : {std::array<int, 4>{8, 8, 8, 30}, {5, 3, 9, 70}, {1, 6, 4, 50}, {7, 7, 1, 10}, {9, 2, 2, 95}}) {
        CAPTURE(nx);
        CAPTURE(ny);
        CAPTURE(nz);
        const std::size_t n = std::size_t(nx) * std::size_t(ny) * std::size_t(nz);
        std::vector<unsigned char> empty(n), reach(n);
        int wrong = 0;
        for (int round = 0; round < 20; ++round) {
            for (auto& e : empty) e = random() % 100 < std::uint32_t(fill) ? 1 : 0;
            stages::macrocellReach(empty.data(), nx, ny, nz, reach.data());
            for (int z = 0; z < nz; ++z)
                for (int y = 0; y < ny; ++y)
                    for (int x = 0; x < nx; ++x) {
                        const std::size_t i = (std::size_t(z) * std::size_t(ny) + std::size_t(y)) * std::size_t(nx) + std::size_t(x);
                        int expect = 255;
                        for (int qz = 0; qz < nz; ++qz)
                            for (int qy = 0; qy < ny; ++qy)
                                for (int qx = 0; qx < nx; ++qx)
                                    if (empty[(std::size_t(qz) * std::size_t(ny) + std::size_t(qy)) * std::size_t(nx) + std::size_t(qx)] != empty[i])
                                        expect = std::min(expect, std::max({std::abs(qx - x), std::abs(qy - y), std::abs(qz - z)}));
                        wrong += int(reach[i]) != expect;
                        longest = std::max(longest, expect == 255 ? 0 : expect);
                    }
        }
        CHECK(wrong == 0);
    }
    CHECK(longest >= 3); // the grids reach past the neighbouring cells
}

TEST_CASE("eight- and sixteen-lane packets give the scalar loop's image bit for bit")
{
    //! The AVX2 and AVX-512 packet loops repeat hd::marchDvr's arithmetic lane by lane: same
    //! bits, with skipping, early termination and (sixteen lanes) lanes that take new rays.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::Supernova, {81, 81, 81});
    stages::TransferFunction tf = grayRamp();
    tf.opacity = {{0, 0}, {0.2, 0}, {1, 1}};
    const int widest = stages::widestPacketLanes();
    // 70x61: under one ray per voxel column of a 32^3 brick, so sixteen lanes prefetch corner
    // rows; 4x that (about 3 a column): they do not (stages::kPrefetchRaysPerColumn).
    struct Case {
        double ert;
        int lanes, scale;
    };
    for (const auto& [ert, lanes, scale] : {Case{1.0, 8, 1}, Case{0.95, 8, 1}, Case{1.0, 16, 1}, Case{0.95, 16, 1}, Case{0.95, 16, 4}}) {
        if (lanes > widest) continue; // no AVX-512 here
        CAPTURE(ert);
        CAPTURE(lanes);
        CAPTURE(scale);
        stages::RenderOptions o;
        o.camera.width = 70 * scale;
        o.camera.height = 61 * scale;
        o.camera.azimuth = 17;
        o.camera.elevation = -28;
        o.transferFunction = tf;
        o.tfRange = std::make_pair(0.0, 1.0);
        o.opacityUnit = 2.0;
        o.brickSize = 32;
        o.ert = ert;
        o.packetLanes = lanes;
        o.packets = false;
        const auto scalar = renderWith(volume, o);
        o.packets = true;
        CHECK(maxAbsDiff(renderWith(volume, o), scalar) == 0.0);
    }
    MESSAGE("widest packet: " << widest << " lanes");
}

#if defined(VX_HAVE_DVR_PACKET16)
TEST_CASE("setupRow16 takes the rays and segment ranges of the scalar set-up")
{
    //! Every lane that setupRow16 decides must match SegmentGrid::count + hd::ownedRange + the
    //! opaque tests; undecided lanes come back as scalar. Random rays through a 65^3 volume
    //! against bricks of several sizes (closed far faces included), two grids.
    if (stages::widestPacketLanes() != 16) return; // no AVX-512 here
    std::uint32_t state = 12345;
    const auto rnd = [&] {
        state = state * 1664525u + 1013904223u;
        return float(state >> 8) * (1.0f / 16777216.0f);
    };
    const hd::VolumeFrame<float> vf{{0, 0, 0}, {1, 1, 1}, {64, 64, 64}};
    long decided = 0, scalar = 0, taken = 0;
    for (int trial = 0; trial < 4000; ++trial) {
        const hd::SegmentGrid<float> grid = trial % 2 ? hd::SegmentGrid<float>{0.5f, 0.5f} : hd::SegmentGrid<float>{0.37f, 0.37f};
        const float size = trial % 3 == 0 ? 8.0f : (trial % 3 == 1 ? 16.0f : 32.0f);
        hd::BrickBox<float> box;
        box.closedHi = 0;
        for (int a = 0; a < 3; ++a) {
            const float lo = size * float(int(rnd() * (64.0f / size)));
            box.lo[a] = lo;
            box.hi[a] = lo + size;
            if (box.hi[a] >= 64) box.closedHi |= 1 << a;
        }
        // Sixteen neighbouring rays from one eye, some axis-parallel, some missing.
        const hd::Vec3f eye{rnd() * 200 - 68, rnd() * 200 - 68, rnd() * 200 - 68};
        const hd::Vec3f target{rnd() * 64, rnd() * 64, rnd() * 64};
        std::array<hd::RaySetup<float>, 16> rays{};
        std::array<std::atomic<float>, 16> opaque;
        for (int l = 0; l < 16; ++l) {
            hd::Vec3f d{target.x - eye.x + float(l) * 0.7f, target.y - eye.y + float(l % 4), target.z - eye.z};
            if (trial % 7 == 0) d.y = 0;
            if (trial % 11 == 0) d.x = 0, d.z = 0;
            d = hd::normalize(d);
            if (!hd::setupRay(eye, d, vf, rays[l])) rays[l].length = 0;
            opaque[l].store(rnd() < 0.2f ? rnd() * 80.0f : std::numeric_limits<float>::infinity());
        }
        const int count = trial % 5 == 0 ? 1 + int(rnd() * 15) : 16;
        const float nearT = rnd() * 100.0f;
        stages::RowSetup16 row;
        stages::setupRow16(rays.data(), opaque.data(), count, nearT, box, grid, row);
        CHECK((row.take & row.scalar) == 0u);
        CHECK(((row.take | row.scalar) >> count) == 0u);
        for (int l = 0; l < count; ++l) {
            if ((row.scalar >> l) & 1) {
                ++scalar;
                continue;
            }
            ++decided;
            const hd::RaySetup<float>& ray = rays[l];
            const float stopU = opaque[l].load();
            bool take = ray.length > 0 && !(ray.tEnter + stopU < nearT);
            int n = 0, a = 0, b = 0;
            if (take) {
                n = grid.count(ray.length);
                const auto mid = [&](int i) { return 0.5f * (grid.start(i) + grid.end(i, n, ray.length)); };
                take = hd::ownedRange(box, ray, grid, n, mid, a, b) && !(stopU < mid(a));
            }
            CAPTURE(trial);
            CAPTURE(l);
            REQUIRE(bool((row.take >> l) & 1) == take);
            if (!take) continue;
            ++taken;
            CHECK(row.n[l] == n);
            CHECK(row.a[l] == a);
            CHECK(row.b[l] == b);
        }
    }
    CHECK(taken > 1000);
    CHECK(scalar * 20 < decided);
    MESSAGE("setupRow16: " << decided << " lanes decided (" << taken << " taken), " << scalar << " left to the scalar set-up");
}
#endif

TEST_CASE("bricks found empty in one frame are not read again in the next, and the image stays the same")
{
    //! Empty bricks are neither cached nor uploaded: the renderer remembers their ranges and
    //! leaves them out of later plans (counted as known empty).
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::Supernova, {65, 65, 65});
    for (const stages::Technique& mode : test::everyTechnique()) {
        if (std::holds_alternative<hd::Mip>(mode) || std::holds_alternative<hd::Average>(mode)) continue; // (every value counts there)
        CAPTURE(std::string(stages::techniqueName(mode)));
        stages::RenderOptions o;
        o.technique = mode;
        o.camera.width = o.camera.height = 48;
        o.brickSize = 8;
        pipeline::LocalTransport t;
        stages::Renderer renderer(volume, o, t);
        const stages::RenderResult first = renderer.render(o.camera);
        const stages::RenderResult second = renderer.render(o.camera);
        REQUIRE(first.stats.bricksEmpty > 0);
        CHECK(first.stats.bricksKnownEmpty == 0);
        CHECK(second.stats.bricksKnownEmpty == first.stats.bricksEmpty);
        CHECK(second.stats.bricksEmpty == first.stats.bricksEmpty);
        CHECK(second.stats.bricksRead == first.stats.bricksRead - first.stats.bricksEmpty);
        CHECK(maxAbsDiff(first.image, second.image) == 0.0);
    }
}

TEST_CASE("a recycled frame image gives the same next frame as a fresh one")
{
    //! Renderer::recycle hands the last image back to be filled again: nothing of the old frame
    //! may show through (MIP leaves uncovered pixels untouched, so its image is cleared; DVR
    //! writes every pixel, identity where no fragment arrived, and is not cleared).
    const auto volume = test::MemoryVolume::constant({9, 9, 9}, 0.7f);
    for (const stages::Technique& mode : test::everyTechnique()) {
        if (std::holds_alternative<hd::Iso>(mode)) continue; // (a constant volume has no isosurface to cover the image)
        CAPTURE(std::string(stages::techniqueName(mode)));
        stages::RenderOptions o;
        o.technique = mode;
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

TEST_CASE("a renderer gives frames of other sizes than its own what fresh renderers of those sizes give")
{
    //! The renderer makes its partition, job and image for its own size up front; a frame of
    //! another size (the same pixel count transposed included) makes new ones.
    const auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, {17, 15, 13});
    for (const stages::Technique& mode : test::everyTechnique()) {
        CAPTURE(std::string(stages::techniqueName(mode)));
        stages::RenderOptions o;
        o.technique = mode;
        o.camera.width = 29;
        o.camera.height = 17;
        o.camera.azimuth = 25;
        o.brickSize = 8;
        pipeline::LocalTransport t;
        stages::Renderer reused(volume, o, t);
        for (const auto& [w, h] : {std::pair{29, 17}, {17, 29}, {29, 17}, {8, 8}}) {
            CAPTURE(w);
            CAPTURE(h);
            stages::CameraOptions c = o.camera;
            c.width = w;
            c.height = h;
            stages::RenderOptions own = o;
            own.camera = c;
            stages::Renderer fresh(volume, own, t);
            const stages::ImageRGBA a = reused.render(c).image, b = fresh.render(c).image;
            REQUIRE(a.width == w);
            REQUIRE(a.height == h);
            CHECK(maxAbsDiff(a, b) == 0.0);
        }
    }
}
