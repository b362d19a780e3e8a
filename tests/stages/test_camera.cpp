#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <initializer_list>
#include <vector>

#include "stages/camera.hpp"
#include "stages/cpu/ray_table.hpp"

using namespace vx;

namespace {
const stages::Bounds kCube{{0, 0, 0}, {10, 20, 30}};
}

TEST_CASE("the default camera is ParaView's: down -z at the center, fitting the bounding sphere")
{
    //! Same camera as ParaView's reset, so images line up with what users know.
    const stages::Camera cam(kCube, {});
    const double r = 0.5 * std::sqrt(100.0 + 400.0 + 900.0);
    const double d = r / std::sin(15.0 * M_PI / 180.0);
    CHECK(cam.focalPoint().x == doctest::Approx(5));
    CHECK(cam.position().x == doctest::Approx(5));
    CHECK(cam.position().y == doctest::Approx(10));
    CHECK(cam.position().z == doctest::Approx(15 + d));
    CHECK(cam.direction().z == doctest::Approx(-1));
    CHECK(cam.viewUp().y == doctest::Approx(1));
}

TEST_CASE("azimuth turns about the view-up and elevation about the right axis")
{
    //! Positive azimuth moves the camera toward +x; elevation 90 looks straight down with view-up -z.
    stages::CameraOptions o;
    o.azimuth = 90;
    const stages::Camera a(kCube, o);
    CHECK(a.direction().x == doctest::Approx(-1));
    CHECK(a.position().x > 5);
    o.azimuth = 0;
    o.elevation = 90;
    const stages::Camera e(kCube, o);
    CHECK(e.direction().y == doctest::Approx(-1));
    CHECK(e.viewUp().z == doctest::Approx(-1));
}

TEST_CASE("projecting a point on a pixel's ray lands on that pixel's center")
{
    //! Footprints come from project(); rays from rayGen(); the two must agree.
    for (bool parallel : {false, true}) {
        stages::CameraOptions o;
        o.width = 40;
        o.height = 30;
        o.azimuth = 25;
        o.elevation = -10;
        o.zoom = 1.7;
        o.parallel = parallel;
        const stages::Camera cam(kCube, o);
        const auto g = cam.rayGen<double>();
        for (int py : {0, 7, 29})
            for (int px : {0, 13, 39}) {
                hd::Vec3d org, dir;
                g.ray(px, py, org, dir);
                const hd::Vec3d p = org + dir * 37.0;
                double x, y;
                REQUIRE(cam.project(p, x, y));
                CHECK(x == doctest::Approx(px + 0.5));
                CHECK(y == doctest::Approx(py + 0.5));
            }
    }
}

TEST_CASE("zoom narrows the view")
{
    //! --zoom 2 halves the view angle (perspective) or the parallel scale (--ortho): every
    //! point's offset from the image center, in x and in y, grows by tan(15 deg) / tan(7.5 deg)
    //! or by exactly 2.
    for (bool parallel : {false, true}) {
        CAPTURE(parallel);
        stages::CameraOptions o;
        o.width = 512;
        o.height = 384;
        o.azimuth = 20;
        o.elevation = 10;
        o.parallel = parallel;
        const stages::Camera c1(kCube, o);
        o.zoom = 2;
        const stages::Camera c2(kCube, o);
        const double grows = parallel ? 2.0 : std::tan(15.0 * M_PI / 180.0) / std::tan(7.5 * M_PI / 180.0);
        for (const hd::Vec3d p : {hd::Vec3d{10, 20, 15}, hd::Vec3d{0, 0, 30}, hd::Vec3d{10, 0, 0}, hd::Vec3d{1, 18, 26}}) {
            CAPTURE(p.x);
            CAPTURE(p.y);
            CAPTURE(p.z);
            double x1, y1, x2, y2;
            REQUIRE(c1.project(p, x1, y1));
            REQUIRE(c2.project(p, x2, y2));
            REQUIRE(std::abs(x1 - 256) > 5); // off the center lines, where a factor shows
            REQUIRE(std::abs(y1 - 192) > 5);
            CHECK(x2 - 256 == doctest::Approx((x1 - 256) * grows));
            CHECK(y2 - 192 == doctest::Approx((y1 - 192) * grows));
        }
    }
}

TEST_CASE("a row's ray set-up gives the scalar RayGen::ray + setupRay bits")
{
    //! setupRayRow does eight rays at a time (AVX2): every field of every ray that meets the
    //! volume, and the miss (length 0) of every other, must equal the scalar pair's. Views
    //! from outside, inside, along an axis (flat directions) and parallel, rows partly and
    //! wholly off the volume, row spans not a multiple of eight.
    const stages::Bounds bounds{{-2, 1, 0.5}, {61, 40, 77}};
    const hd::VolumeFrame<float> vf{{-2, 1, 0.5f}, {1, 1, 0.5f}, {63, 39, 38.25f}}; // spacing (1, 1, 2)
    struct View {
        double azimuth, elevation, dolly, zoom;
        bool parallel;
    };
    long hits = 0, misses = 0;
    for (const View v : {View{0, 0, 1, 1, false}, View{33, -21, 1, 1.3, false}, View{90, 0, 1, 1, false}, View{0, 90, 1, 1, false},
                         View{-140, 35, 5, 1, false}, View{0, 0, 1, 1, true}, View{47, 12, 1, 0.7, true}, View{12, 0, 1, 3, false}}) {
        CAPTURE(v.azimuth);
        CAPTURE(v.elevation);
        CAPTURE(v.parallel);
        stages::CameraOptions o;
        o.width = 101;
        o.height = 67;
        o.azimuth = v.azimuth, o.elevation = v.elevation, o.dolly = v.dolly, o.zoom = v.zoom, o.parallel = v.parallel;
        const auto gen = stages::Camera(bounds, o).rayGen<float>();
        std::vector<hd::RaySetup<float>> row(std::size_t(o.width));
        for (int y = 0; y < o.height; ++y) {
            const int x0 = y % 5, x1 = o.width - y % 3;
            stages::setupRayRow(gen, vf, y, x0, x1, row.data());
            for (int x = x0; x < x1; ++x) {
                hd::Vec3f org, dir;
                gen.ray(x, y, org, dir);
                hd::RaySetup<float> want{};
                const bool hit = hd::setupRay(org, dir, vf, want);
                const hd::RaySetup<float>& got = row[std::size_t(x)];
                if (!hit) {
                    ++misses;
                    CHECK(got.length == 0.0f);
                    continue;
                }
                ++hits;
                const float* a = &got.enter.x;
                const float* b = &want.enter.x;
                int same = 0;
                for (int i = 0; i < 14; ++i) same += std::memcmp(a + i, b + i, sizeof(float)) == 0;
                CHECK(same == 14);
            }
        }
    }
    CHECK(hits > 20000);
    CHECK(misses > 1000);
}
