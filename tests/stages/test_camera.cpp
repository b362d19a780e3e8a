#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <initializer_list>
#include <string>
#include <vector>

#include "pipeline/error.hpp"
#include "stages/camera.hpp"
#include "stages/camera_file.hpp"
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

namespace {

const stages::Bounds kWavelet{{0, 0, 0}, {20, 10, 5}}; // pvpython's Wavelet with WholeExtent 0 20 0 10 0 5

void checkVec(const hd::Vec3d& got, const hd::Vec3d& want, double eps = 1e-9)
{
    CHECK(got.x == doctest::Approx(want.x).epsilon(eps).scale(1));
    CHECK(got.y == doctest::Approx(want.y).epsilon(eps).scale(1));
    CHECK(got.z == doctest::Approx(want.z).epsilon(eps).scale(1));
}

std::string cameraError(const stages::Bounds& b, const stages::CameraOptions& o)
{
    try {
        stages::Camera c(b, o);
    } catch (const InputError& e) {
        return e.what();
    }
    return "(no error)";
}

} // namespace

TEST_CASE("--view looks along an axis with ParaView's view-up, fitted to the bounds")
{
    //! ParaView's "Set view direction to +X" looks down +x (from the -x side) with view-up +z;
    //! +-y also take +z, +-z take +y; then the reset: the center, at radius / sin(15 deg).
    const double d = 0.5 * std::sqrt(400.0 + 100.0 + 25.0) / std::sin(15.0 * M_PI / 180.0);
    const hd::Vec3d center{10, 5, 2.5};
    struct Want {
        stages::ViewAxis axis;
        hd::Vec3d direction, up;
    };
    for (const Want& w : {Want{stages::ViewAxis::PlusX, {1, 0, 0}, {0, 0, 1}}, Want{stages::ViewAxis::MinusX, {-1, 0, 0}, {0, 0, 1}},
                          Want{stages::ViewAxis::PlusY, {0, 1, 0}, {0, 0, 1}}, Want{stages::ViewAxis::MinusY, {0, -1, 0}, {0, 0, 1}},
                          Want{stages::ViewAxis::PlusZ, {0, 0, 1}, {0, 1, 0}}, Want{stages::ViewAxis::MinusZ, {0, 0, -1}, {0, 1, 0}}}) {
        CAPTURE(int(w.axis));
        stages::CameraOptions o;
        o.view = w.axis;
        const stages::Camera c(kWavelet, o);
        checkVec(c.direction(), w.direction);
        checkVec(c.viewUp(), w.up);
        checkVec(c.focalPoint(), center);
        checkVec(c.position(), center - w.direction * d);
    }
    // pvpython 5.11, ResetActiveCameraToPositiveX then ResetCamera on that Wavelet:
    stages::CameraOptions o;
    o.view = stages::ViewAxis::PlusX;
    checkVec(stages::Camera(kWavelet, o).position(), {-34.264282146824215, 5.0, 2.5}, 1e-14);
}

TEST_CASE("a view angle given narrows the fitted camera without moving it, as ParaView's reset")
{
    //! ParaView's ResetCamera fits at 30 degrees and restores that angle; CameraViewAngle set
    //! afterwards changes the angle only: the distance stays radius / sin(15 deg).
    const double d = 0.5 * std::sqrt(400.0 + 100.0 + 25.0) / std::sin(15.0 * M_PI / 180.0);
    stages::CameraOptions o;
    o.height = 64;
    o.view = stages::ViewAxis::MinusY;
    o.viewAngle = 20;
    const stages::Camera c(kWavelet, o);
    checkVec(c.position(), hd::Vec3d{10, 5, 2.5} + hd::Vec3d{0, d, 0});
    CHECK(c.viewAngle() == 20);
    CHECK(c.pixelSize() == doctest::Approx(2 * std::tan(10.0 * M_PI / 180.0) / 64));
}

TEST_CASE("position, focal point and view-up replace the reset camera's, and turns follow in order")
{
    //! Hand-derived: from +x looking at the origin with view-up +z the right axis is +y;
    //! roll 90 turns the view-up about the view direction (-x) to +y; azimuth 90 about +z
    //! moves the camera to +y; elevation 90 then lifts it over the focal point, view-up -y.
    stages::CameraOptions o;
    o.position = hd::Vec3d{10, 0, 0};
    o.focalPoint = hd::Vec3d{0, 0, 0};
    o.viewUp = hd::Vec3d{0, 0, 2}; // any length
    const stages::Camera plain(kWavelet, o);
    checkVec(plain.position(), {10, 0, 0});
    checkVec(plain.direction(), {-1, 0, 0});
    checkVec(plain.right(), {0, 1, 0});
    checkVec(plain.viewUp(), {0, 0, 1});
    o.roll = 90;
    const stages::Camera rolled(kWavelet, o);
    checkVec(rolled.viewUp(), {0, 1, 0});
    checkVec(rolled.right(), {0, 0, -1});
    o.roll = 0;
    o.azimuth = 90;
    checkVec(stages::Camera(kWavelet, o).position(), {0, 10, 0});
    o.elevation = 90;
    const stages::Camera over(kWavelet, o);
    checkVec(over.position(), {0, 0, 10});
    checkVec(over.viewUp(), {0, -1, 0});
    // A view-up that is not orthogonal to the view direction is made so (ParaView's view matrix).
    stages::CameraOptions slanted;
    slanted.position = hd::Vec3d{0, 0, 10};
    slanted.focalPoint = hd::Vec3d{0, 0, 0};
    slanted.viewUp = hd::Vec3d{0, 1, 1};
    checkVec(stages::Camera(kWavelet, slanted).viewUp(), {0, 1, 0});
    // Only the focal point given: the reset position stays, the camera turns toward it.
    stages::CameraOptions focal;
    focal.focalPoint = hd::Vec3d{10, 5, 0};
    const stages::Camera toward(kWavelet, focal);
    checkVec(toward.position(), stages::Camera(kWavelet, {}).position());
    checkVec(toward.focalPoint(), {10, 5, 0});
}

TEST_CASE("a full camera sequence matches pvpython's vtkCamera")
{
    //! pvpython 5.11 on the Wavelet above: SetPosition(30, -40, 20), SetFocalPoint(10, 5, 2.5),
    //! SetViewUp(0, 0.3, 1), Azimuth(30), Elevation(20), Roll(15), Dolly(1.5), Zoom(2),
    //! OrthogonalizeViewUp: the position, view-up and view angle it reported.
    stages::CameraOptions o;
    o.position = hd::Vec3d{30, -40, 20};
    o.focalPoint = hd::Vec3d{10, 5, 2.5};
    o.viewUp = hd::Vec3d{0, 0.3, 1};
    o.azimuth = 30, o.elevation = 20, o.roll = 15, o.dolly = 1.5, o.zoom = 2;
    const stages::Camera c(kWavelet, o);
    checkVec(c.position(), {35.233015450070496, -9.39757698564886, 21.73261805183337}, 1e-12);
    checkVec(c.focalPoint(), {10, 5, 2.5});
    checkVec(c.viewUp(), {-0.1571270469048178, 0.6805765725003138, 0.715630225811275}, 1e-12);
    CHECK(c.viewAngle() == doctest::Approx(15.0));
    CHECK(c.parallelScale() == doctest::Approx(0.5 * std::sqrt(525.0))); // the reset radius: zoom divides the view angle
}

TEST_CASE("a saved camera starts the view and options replace its parts")
{
    //! A .pvcc camera is taken as it is (no reset): its view angle and parallel scale apply,
    //! --view-angle overrides the file's, --ortho the projection, and --view contradicts it.
    stages::SavedCamera saved;
    saved.position = {1, 2, 30};
    saved.focalPoint = {1, 2, 3};
    saved.viewUp = {0, 1, 0};
    saved.viewAngle = 20;
    saved.parallelScale = 4;
    saved.source = "saved.pvcc";
    stages::CameraOptions o;
    o.height = 100;
    o.saved = saved;
    const stages::Camera c(kWavelet, o);
    checkVec(c.position(), {1, 2, 30});
    CHECK(c.viewAngle() == 20);
    CHECK(c.pixelSize() == doctest::Approx(2 * std::tan(10.0 * M_PI / 180.0) / 100));
    o.parallel = true;
    CHECK(stages::Camera(kWavelet, o).pixelSize() == doctest::Approx(8.0 / 100));
    o.viewAngle = 40;
    CHECK(stages::Camera(kWavelet, o).viewAngle() == 40);
    o.viewUp = hd::Vec3d{1, 0, 0};
    checkVec(stages::Camera(kWavelet, o).viewUp(), {1, 0, 0});
    o.view = stages::ViewAxis::PlusX;
    CHECK(cameraError(kWavelet, o).find("--camera and --view exclude each other") != std::string::npos);
}

TEST_CASE("contradictory cameras are one-line errors naming what set them")
{
    //! No view direction (position at the focal point), a view-up along it or of zero length,
    //! a view angle outside (0, 180): refused, naming the option (or the saved camera's file).
    stages::CameraOptions o;
    o.viewUp = hd::Vec3d{0, 0, 1}; // the default camera looks down -z
    CHECK(cameraError(kWavelet, o) == "--view-up 0,0,1 is parallel to the view direction 0,0,-1: give a view-up across it");
    o.viewUp = hd::Vec3d{0, 0, 0};
    CHECK(cameraError(kWavelet, o).find("--view-up 0,0,0: the view-up must not be zero") == 0);
    o.viewUp.reset();
    o.position = hd::Vec3d{10, 5, 2.5}; // the reset focal point
    CHECK(cameraError(kWavelet, o).find("--position 10,5,2.5: the camera position 10,5,2.5 is the focal point") == 0);
    o.position.reset();
    o.viewAngle = 180;
    CHECK(cameraError(kWavelet, o).find("--view-angle 180: need a number of degrees in (0, 180)") == 0);
    stages::SavedCamera up;
    up.position = {0, 0, 5};
    up.viewUp = {0, 0, -3};
    up.source = "up.pvcc";
    stages::CameraOptions s;
    s.saved = up;
    CHECK(cameraError(kWavelet, s).find("up.pvcc: CameraViewUp 0,0,-3 is parallel to the view direction") == 0);
    for (const std::string& m : {cameraError(kWavelet, o), cameraError(kWavelet, s)}) CHECK(m.find('\n') == std::string::npos);
}

TEST_CASE("a camera file ParaView saved reads back as its camera")
{
    //! tests/stages/cameras/paraview_5_11.pvcc is "Save Camera" output of ParaView 5.11
    //! (vtkSMCameraConfigurationWriter): position, focal point, view-up, view angle, parallel
    //! scale and projection come back; the properties that do not change the image are ignored.
    const std::string file = VX_TEST_SOURCE_DIR "/stages/cameras/paraview_5_11.pvcc";
    const stages::SavedCamera c = stages::readCameraFile(file);
    checkVec(c.position, {40, -30, 25});
    checkVec(c.focalPoint, {10, 5, 2.5});
    checkVec(c.viewUp, {0, 0, 1});
    CHECK(c.viewAngle == 25);
    REQUIRE(c.parallelScale);
    CHECK(*c.parallelScale == 7.5);
    CHECK(c.parallel);
    CHECK(c.source == file);
}

TEST_CASE("malformed camera files are one-line errors naming the file")
{
    //! Not XML, another root, missing or repeated properties, bad counts, indices and numbers,
    //! a DOCTYPE (no entity expansion), and a file that is too large: each an InputError that
    //! names the file and says what is wrong.
    const auto property = [](const char* name, std::initializer_list<const char*> values) {
        std::string s = std::string("<Property name=\"") + name + "\" number_of_elements=\"" + std::to_string(values.size()) + "\">";
        int i = 0;
        for (const char* v : values) s += "<Element index=\"" + std::to_string(i++) + "\" value=\"" + v + "\"/>";
        return s + "</Property>";
    };
    const std::string good = property("CameraPosition", {"0", "0", "5"}) + property("CameraFocalPoint", {"0", "0", "0"}) +
                             property("CameraViewUp", {"0", "1", "0"});
    const auto file = [](const std::string& props) { return "<PVCameraConfiguration><Proxy>" + props + "</Proxy></PVCameraConfiguration>"; };
    CHECK(stages::parseCameraFile(file(good), "ok.pvcc").position.z == 5);
    struct Case {
        std::string xml, says;
    };
    const std::vector<Case> cases{
        {"<PVCameraConfiguration><Proxy>", "XML error at line 1: no element found"},
        {"{\"camera\": 1}", "not a ParaView camera file: XML error at line 1: not well-formed"},
        {"<ParaView/>", "the root element is <ParaView>, not <PVCameraConfiguration>"},
        {file(property("CameraPosition", {"0", "0", "5"}) + property("CameraFocalPoint", {"0", "0", "0"})), "no CameraViewUp property"},
        {file(good + property("CameraViewUp", {"1", "0", "0"})), "CameraViewUp is given twice"},
        {file(good + property("CameraViewAngle", {"30", "1"})), "CameraViewAngle must have number_of_elements=\"1\""},
        {file(good + property("CameraViewAngle", {"nan"})), "CameraViewAngle[0]: value \"nan\" is not a finite number"},
        {file(good + property("CameraViewAngle", {"1e999"})), "is not a finite number"},
        {file(good + property("CameraViewAngle", {"0"})), "CameraViewAngle must be in (0, 180) degrees"},
        {file(good + property("CameraParallelScale", {"-1"})), "CameraParallelScale must be a positive number"},
        {file(good + property("CameraParallelProjection", {"2"})), "CameraParallelProjection must be 0 or 1"},
        {file(good + "<Property name=\"CameraViewAngle\" number_of_elements=\"1\"><Element index=\"3\" value=\"1\"/></Property>"),
         "CameraViewAngle: an Element's index must be 0..0"},
        {file(good + "<Property name=\"CameraViewAngle\" number_of_elements=\"1\"></Property>"), "CameraViewAngle[0] is missing"},
        {"<!DOCTYPE x [<!ENTITY a \"aaaa\">]><PVCameraConfiguration/>", "a DOCTYPE declaration"},
        {std::string(2u << 20, ' '), "larger than 1 MiB"},
    };
    for (const Case& c : cases) {
        CAPTURE(c.says);
        std::string message = "(no error)";
        try {
            stages::parseCameraFile(c.xml, "bad.pvcc");
        } catch (const InputError& e) {
            message = e.what();
        }
        CHECK(message.find("bad.pvcc: ") == 0);
        CHECK(message.find(c.says) != std::string::npos);
        CHECK(message.find('\n') == std::string::npos);
    }
}
