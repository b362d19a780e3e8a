// Shading and isosurfaces against their definitions: a sphere of the field r^2, whose trilinear
// interpolant central differences differentiate exactly (the interpolation error of x^2 has
// period one voxel, so it cancels in f(x + 1) - f(x - 1)): every gradient is 2 (p - c), the
// analytic normal. Isosurfaces of it are checked where the interpolated field crosses the
// value, for steps from a quarter voxel to four.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "gpu/hd/iso.hpp"
#include "gpu/hd/lighting.hpp"
#include "gpu/hd/shaded_dvr.hpp"
#include "memory_volume.hpp"
#include "render_helpers.hpp"
#include "stages/reference.hpp"
#include "stages/render.hpp"

using namespace vx;
using test::renderWith;

namespace {

constexpr int kN = 41;          ///< voxels per axis
constexpr double kC = 20.0;     ///< the sphere's center, every axis
constexpr double kRadius = 12.0;

/// f = |x - c|^2 on the grid.
test::MemoryVolume radialField()
{
    std::vector<float> v(std::size_t(kN) * kN * kN);
    for (int z = 0; z < kN; ++z)
        for (int y = 0; y < kN; ++y)
            for (int x = 0; x < kN; ++x)
                v[std::size_t((z * kN + y) * kN + x)] = float((x - kC) * (x - kC) + (y - kC) * (y - kC) + (z - kC) * (z - kC));
    return test::MemoryVolume({kN, kN, kN}, std::move(v));
}

/// White, fully opaque at every value.
stages::TransferFunction white()
{
    return test::constantTf(1, 1, 1, 1);
}

hd::Iso isoAt(double v)
{
    hd::Iso iso;
    iso.values[0] = float(v);
    iso.count = 1;
    iso.lighting = {0.1f, 0.7f, 0.2f, 10.0f};
    return iso;
}

/// The lit brightness of a white surface with unit normal n under the headlight l = +z seen
/// down -z in parallel projection (v = l, h = l): VTK's Blinn-Phong, two-sided.
double blinnPhong(const hd::Lighting& L, double nz)
{
    const double d = std::abs(nz);
    return L.ambient + L.diffuse * d + L.specular * std::pow(d, double(L.power));
}

/// The crossing of v along x on the grid line (y, z) from the +x side inward: the interpolant
/// there is the piecewise linear one between voxel values.
double crossingAlongX(test::MemoryVolume& field, int y, int z, double v)
{
    for (int x = kN - 1; x > 0; --x) {
        const double f1 = field.at(x, y, z), f0 = field.at(x - 1, y, z);
        if ((f1 < v) != (f0 < v)) return x - (v - f1) / (f0 - f1);
    }
    return -1;
}

} // namespace

TEST_CASE("isosurfaces lie where the interpolated field crosses the value, for steps of 0.25 to 4 voxels")
{
    //! Rays down -x along grid lines, where trilinear interpolation is linear between voxels:
    //! the exact crossing is known in closed form; hd::Iso (the one march of every backend)
    //! must find it within 1e-3 voxel whatever the step, with and without jitter.
    auto volume = radialField();
    std::vector<float> data(std::size_t(kN) * kN * kN);
    volume.read({0, 0, 0}, {kN, kN, kN}, data);
    const hd::BrickView view{data.data(), kN, kN, kN, kN, long(kN) * kN, {0, 0, 0}};
    const hd::VolumeFrame<double> vf{{0, 0, 0}, {1, 1, 1}, {kN - 1.0, kN - 1.0, kN - 1.0}};
    hd::Iso iso = isoAt(kRadius * kRadius);
    iso.shade = false; // (where the crossing is does not depend on its color)
    static const float rgba[8] = {1, 1, 1, 1, 1, 1, 1, 1}, unit[2] = {1, 1};
    const hd::TfTable tf{rgba, unit, 2, 0.0f, 1.0f};
    const hd::MarchParams<double, hd::TfTable> m{tf, {nullptr, 0, 0, 0}, 1.0, -1.0, {0, 0, 1}, {1, 1, 1}};
    int checked = 0;
    for (double step : {0.25, 0.5, 1.0, 1.7, 2.0, 3.0, 4.0})
        for (int y : {20, 23, 26, 29})
            for (int z : {20, 17, 27}) {
                hd::RaySetup<double> ray{};
                REQUIRE(hd::setupRay<double>({kN + 5.0, double(y), double(z)}, {-1, 0, 0}, vf, ray));
                for (double first : {step, step * 0.37}) {
                    const hd::SegmentGrid<double> grid{step, first};
                    const hd::RaySpan<double> span = hd::wholeSpan<hd::SampleAt::Boundaries>(ray, grid);
                    auto p = iso.start<double>();
                    long taken = 0;
                    iso.march(ray, span, view, m, nullptr, p, taken);
                    const double exact = crossingAlongX(volume, y, z, kRadius * kRadius);
                    if (exact < 0) {
                        CHECK(p.found == 0u);
                        continue;
                    }
                    CAPTURE(step);
                    CAPTURE(y);
                    CAPTURE(z);
                    REQUIRE(p.found == 1u);
                    const double x = ray.enter.x - p.t[0]; // (the ray runs down x from the entry face)
                    CHECK(std::abs(x - exact) < 1e-3);
                    ++checked;
                }
            }
    CHECK(checked > 100);
}

TEST_CASE("a lit isosurface shows the analytic normal's Blinn-Phong brightness")
{
    //! Parallel view down -z under the headlight: a pixel's brightness is ambient + diffuse |n.z|
    //! + specular |n.z|^power of the sphere's normal where its ray meets the surface, within the
    //! interpolation's displacement of the surface.
    const auto volume = radialField();
    stages::RenderOptions o;
    o.technique = isoAt(kRadius * kRadius);
    o.camera.width = o.camera.height = 96;
    o.camera.parallel = true;
    o.transferFunction = white();
    o.tfRange = std::make_pair(0.0, 2.0 * kRadius * kRadius);
    const hd::Lighting L = std::get<hd::Iso>(o.technique).lighting;
    const stages::Bounds bounds{{0, 0, 0}, {kN - 1.0, kN - 1.0, kN - 1.0}};
    const auto g = stages::Camera(bounds, o.camera).rayGen<double>();
    for (int brick : {8, 64}) {
        CAPTURE(brick);
        o.brickSize = brick;
        for (const bool reference : {false, true}) {
            CAPTURE(reference);
            const auto img = reference ? stages::renderReference(volume, o).image : renderWith(volume, o);
            int checked = 0;
            double worst = 0;
            for (int y = 0; y < o.camera.height; ++y)
                for (int x = 0; x < o.camera.width; ++x) {
                    hd::Vec3d org, dir;
                    g.ray(x, y, org, dir);
                    const double dx = org.x - kC, dy = org.y - kC, d2 = dx * dx + dy * dy;
                    const float* px = &img.rgba[std::size_t(4 * (y * o.camera.width + x))];
                    if (d2 > (kRadius + 0.5) * (kRadius + 0.5)) {
                        CHECK(px[3] == 0.0f);
                        continue;
                    }
                    if (d2 > (kRadius - 1) * (kRadius - 1)) continue; // the rim: normals turn fast
                    const double nz = std::sqrt(kRadius * kRadius - d2) / kRadius;
                    worst = std::max(worst, std::abs(double(px[0]) - blinnPhong(L, nz)));
                    CHECK(px[3] == doctest::Approx(1.0));
                    ++checked;
                }
            MESSAGE("brick " << brick << (reference ? std::string(" reference") : std::string()) << ": " << checked << " pixels, worst "
                              << worst * 255 << "/255");
            CHECK(checked > 600);
            // The interpolated field's surface lies up to 0.75 / (2 r) = 0.03 voxel off the
            // sphere (x^2 interpolates with an error up to 1/4 per axis), which turns the
            // normal at the rim by up to about 0.005.
            CHECK(worst < 5e-3);
        }
    }
}

TEST_CASE("shaded DVR of an opaque sphere shows the analytic normal's Blinn-Phong brightness")
{
    //! An opacity step at the sphere (opaque inside, transparent outside): each ray ends on its
    //! first sample inside, lit by the exact gradient there, at most a step from the surface.
    //! Shading off gives the flat color; shading on, ambient + diffuse |n.z| + specular |n.z|^p.
    const auto volume = radialField();
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 96;
    o.camera.parallel = true;
    o.step = 0.25;
    o.ert = 1.0;
    stages::TransferFunction tf = white();
    tf.opacity = {{0, 1}, {0.5, 1}, {0.5001, 0}, {1, 0}};
    o.transferFunction = tf;
    o.tfRange = std::make_pair(0.0, 2.0 * kRadius * kRadius);
    hd::ShadedDvr shaded;
    o.technique = shaded;
    const stages::Bounds bounds{{0, 0, 0}, {kN - 1.0, kN - 1.0, kN - 1.0}};
    const auto g = stages::Camera(bounds, o.camera).rayGen<double>();
    const auto img = renderWith(volume, o);
    int checked = 0;
    double worst = 0;
    for (int y = 0; y < o.camera.height; ++y)
        for (int x = 0; x < o.camera.width; ++x) {
            hd::Vec3d org, dir;
            g.ray(x, y, org, dir);
            const double dx = org.x - kC, dy = org.y - kC, d2 = dx * dx + dy * dy;
            if (d2 > (kRadius - 2) * (kRadius - 2)) continue;
            const float* px = &img.rgba[std::size_t(4 * (y * o.camera.width + x))];
            const double nz = std::sqrt(kRadius * kRadius - d2) / kRadius;
            worst = std::max(worst, std::abs(double(px[0]) - blinnPhong(shaded.lighting, nz)));
            ++checked;
        }
    MESSAGE(checked << " pixels, worst " << worst * 255 << "/255");
    CHECK(checked > 500);
    // (the sample lies up to a quarter voxel inside the surface: its normal is radial there)
    CHECK(worst < 0.02);
}

TEST_CASE("a homogeneous region lit has no specular and no NaN, and NaN voxels near a surface leave the image finite")
{
    //! A zero gradient has no direction: ambient only. NaN voxels make their probes' gradients
    //! NaN: ambient only as well, never a NaN pixel.
    const hd::Lighting L;
    float rgb[3] = {1, 1, 1};
    L.shade(rgb, hd::Vec3f{0, 0, 0}, hd::Vec3f{0, 0, 1}, hd::Vec3f{0, 0, 1});
    CHECK(rgb[0] == doctest::Approx(L.ambient));
    float nan[3] = {1, 1, 1};
    L.shade(nan, hd::Vec3f{NAN, 0, 0}, hd::Vec3f{0, 0, 1}, hd::Vec3f{0, 0, 1});
    CHECK(nan[0] == doctest::Approx(L.ambient));

    auto volume = radialField();
    for (int i = 0; i < 40; ++i) volume.at(20 + (i % 5), 20 + (i / 5) % 4, 31 + i % 3) = NAN; // on the front of the sphere
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 48;
    o.transferFunction = white();
    o.tfRange = std::make_pair(0.0, 2.0 * kRadius * kRadius);
    for (const stages::Technique& t : {stages::Technique(hd::ShadedDvr{}), stages::Technique(isoAt(kRadius * kRadius))}) {
        o.technique = t;
        const auto img = renderWith(volume, o);
        CHECK(std::all_of(img.rgba.begin(), img.rgba.end(), [](float v) { return std::isfinite(v); }));
        const auto ref = stages::renderReference(volume, o).image;
        CHECK(std::all_of(ref.rgba.begin(), ref.rgba.end(), [](float v) { return std::isfinite(v); }));
    }
}

TEST_CASE("shaded default settings stay within 1/255 (p99) of the shaded reference")
{
    //! The default TF, ert and camera, lit with VTK's coefficients at the shaded default step
    //! (stages::defaultStep): supernova (a turbulent shell) and a smooth sphere. Marschner-Lobb,
    //! near the grid's limit, is further off (its figures are in the benchmark document).
    const auto supernova = test::MemoryVolume::synthetic(storage::SyntheticKind::Supernova, {64, 64, 64});
    const auto sphere = test::MemoryVolume::synthetic(storage::SyntheticKind::Sphere, {48, 48, 48});
    for (const auto* volume : {&supernova, &sphere}) {
        stages::RenderOptions o;
        o.camera.width = o.camera.height = 96;
        o.camera.azimuth = 30;
        o.camera.elevation = 20;
        o.technique = hd::ShadedDvr{};
        o.step = stages::defaultStep(o.technique);
        const auto e = stages::compareImages(renderWith(*volume, o), stages::renderReference(*volume, o).image);
        MESSAGE(std::string(volume == &supernova ? "supernova" : "sphere") << " shaded: p99 " << e.p99 * 255 << "/255, max "
                                                                            << e.maxAbs * 255 << "/255, rmse " << e.rmse);
        CHECK(e.p99 <= 1.0 / 255);
    }
}

TEST_CASE("--shade and iso options are refused where they do not apply")
{
    const auto volume = test::MemoryVolume::constant({4, 4, 4}, 0.5f);
    stages::RenderOptions o;
    o.camera.width = o.camera.height = 4;
    o.technique = hd::Iso{}; // no values
    CHECK_THROWS_AS(renderWith(volume, o), InputError);
    CHECK_THROWS_AS(stages::litTechnique(hd::Mip{}, hd::Lighting{}), InputError);
    CHECK(std::holds_alternative<hd::ShadedDvr>(stages::litTechnique(hd::Dvr{}, hd::Lighting{})));
    o.technique = hd::ShadedDvr{};
    o.preintegrate = true;
    CHECK_THROWS_AS(renderWith(volume, o), InputError);
}
