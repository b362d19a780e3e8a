// Helpers shared by the stages tests: small transfer functions, one-call rendering, image diffs.
#pragma once

#include <algorithm>
#include <cmath>

#include "pipeline/transport.hpp"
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

} // namespace vx::test
