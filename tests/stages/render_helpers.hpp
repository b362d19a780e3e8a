// Helpers shared by the stages tests: small transfer functions, one-call rendering, image diffs.
#pragma once

#include <algorithm>
#include <cmath>
#include <variant>
#include <vector>

#include <doctest/doctest.h>

#include "memory_volume.hpp"
#include "pipeline/transport.hpp"
#include "stages/camera.hpp"
#include "stages/render.hpp"

namespace vx::test {

inline stages::TransferFunction constantTf(double r, double g, double b, double a)
{
    stages::TransferFunction tf;
    tf.name = "constant";
    tf.colors = {{0, r, g, b}, {1, r, g, b}};
    tf.opacity = {{0, a}, {1, a}};
    return tf;
}

inline stages::TransferFunction grayRamp()
{
    stages::TransferFunction tf;
    tf.name = "gray";
    tf.colors = {{0, 0, 0, 0}, {1, 1, 1, 1}};
    tf.opacity = {{0, 0}, {1, 1}};
    return tf;
}

/// Every technique, with parameters for volumes of values in about [0, 1]: the --mode ones,
/// shaded DVR and isosurfaces at 0.3 and 0.55.
inline std::vector<stages::Technique> everyTechnique()
{
    std::vector<stages::Technique> all;
    for (const stages::Technique& t : stages::allTechniques())
        if (!std::holds_alternative<hd::Iso>(t)) all.push_back(t);
    all.push_back(hd::ShadedDvr{});
    hd::Iso iso;
    iso.values[0] = 0.3f;
    iso.values[1] = 0.55f;
    iso.count = 2;
    all.push_back(iso);
    return all;
}

inline stages::ImageRGBA renderWith(const storage::VolumeSource& v, const stages::RenderOptions& o)
{
    pipeline::LocalTransport t;
    return stages::render(v, o, t).image;
}

/// Largest channel difference; the images must have the same size.
inline double maxAbsDiff(const stages::ImageRGBA& a, const stages::ImageRGBA& b)
{
    if (a.rgba.size() != b.rgba.size()) return INFINITY;
    double m = 0;
    for (std::size_t i = 0; i < a.rgba.size(); ++i) m = std::max(m, double(std::abs(a.rgba[i] - b.rgba[i])));
    return m;
}

/// The homogeneous-medium check shared by the CPU and CUDA tests: a parallel view of a box
/// whose x/y extent starts at the origin, camera as rendered. Coverage comes from the same
/// camera in double: pixels whose ray passes inside the x/y extent must be rgb * expected and
/// expected in alpha within tol, the others exactly 0; rays within 1e-3 of the silhouette are
/// left out. Returns the covered pixels checked.
inline int checkHomogeneousImage(const stages::ImageRGBA& img, const stages::CameraOptions& camera, const stages::Bounds& bounds,
                                 const double rgb[3], double expected, double tol)
{
    const stages::Camera cam(bounds, camera);
    const auto g = cam.rayGen<double>();
    const double ex = bounds.hi.x, ey = bounds.hi.y;
    int covered = 0;
    for (int y = 0; y < camera.height; ++y)
        for (int x = 0; x < camera.width; ++x) {
            hd::Vec3d org, dir;
            g.ray(x, y, org, dir);
            const float* p = &img.rgba[std::size_t(4 * (y * camera.width + x))];
            const double mx = std::min(org.x, ex - org.x), my = std::min(org.y, ey - org.y);
            if (std::abs(mx) < 1e-3 || std::abs(my) < 1e-3) continue; // on the silhouette
            if (mx > 0 && my > 0) {
                ++covered;
                CHECK(std::abs(p[3] - expected) < tol);
                for (int c = 0; c < 3; ++c) CHECK(std::abs(p[c] - rgb[c] * expected) < tol);
            } else {
                for (int c = 0; c < 4; ++c) CHECK(p[c] == 0.0f);
            }
        }
    return covered;
}

/// The homogeneous-medium scene: a constant 20x16x12 volume of spacing (1, 1, 1.5) under a
/// constant TF of opacity a = 0.05 per unit length, seen down z in a parallel view; every ray
/// inside the x/y extent crosses L = 16.5 of it, so a covered pixel is 1 - (1 - a)^L in alpha
/// and rgb times that in color.
struct HomogeneousMedium {
    static constexpr double a = 0.05, unit = 1.0;
    MemoryVolume volume = MemoryVolume::constant({20, 16, 12}, 0.5f, {1.0, 1.0, 1.5});
    stages::Bounds bounds{{0, 0, 0}, {19, 15, 16.5}};
    double rgb[3] = {0.2, 0.4, 0.6};
    double expected = 1.0 - std::pow(1.0 - a, 16.5 / unit);

    stages::RenderOptions options(double step, int width, int height) const
    {
        stages::RenderOptions o;
        o.camera.width = width;
        o.camera.height = height;
        o.camera.parallel = true;
        o.transferFunction = constantTf(rgb[0], rgb[1], rgb[2], a);
        o.tfRange = std::make_pair(0.0, 1.0);
        o.opacityUnit = unit;
        o.step = step;
        o.ert = 1.0;
        return o;
    }
};

/// The homogeneous-medium test both backends run: steps 0.1, 0.37, 1 and 2.5, bricks of 4 and
/// 64, 48x40 pixels; every covered pixel within tol (checkHomogeneousImage).
/// render(volume, options) renders one frame (the CUDA test sets its backend there).
template <class Render>
void checkHomogeneousMedium(Render&& render, double tol)
{
    const HomogeneousMedium scene;
    for (double step : {0.1, 0.37, 1.0, 2.5})
        for (int brick : {4, 64}) {
            CAPTURE(step);
            CAPTURE(brick);
            stages::RenderOptions o = scene.options(step, 48, 40);
            o.brickSize = brick;
            CHECK(checkHomogeneousImage(render(scene.volume, o), o.camera, scene.bounds, scene.rgb, scene.expected, tol) > 300);
        }
}

} // namespace vx::test
