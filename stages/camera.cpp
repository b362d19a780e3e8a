#include "stages/camera.hpp"

#include <cmath>
#include <numbers>

#include "pipeline/error.hpp"

namespace vx::stages {
namespace {

using hd::Vec3d;

/// Rodrigues rotation of v about the unit axis k by angle (radians).
Vec3d rotate(const Vec3d& v, const Vec3d& k, double angle)
{
    const double c = std::cos(angle), s = std::sin(angle);
    return v * c + hd::cross(k, v) * s + k * (hd::dot(k, v) * (1 - c));
}

double radians(double degrees) { return degrees * std::numbers::pi / 180.0; }

} // namespace

Camera::Camera(const Bounds& b, const CameraOptions& o) : m_width(o.width), m_height(o.height), m_parallel(o.parallel)
{
    if (o.width < 1 || o.height < 1) throw InputError("image size must be at least 1x1");
    if (!(o.zoom > 0) || !std::isfinite(o.zoom)) throw InputError("--zoom must be a positive number");
    if (!std::isfinite(o.azimuth) || !std::isfinite(o.elevation)) throw InputError("camera angles must be finite");
    if (!(o.dolly > 0) || !std::isfinite(o.dolly)) throw InputError("--dolly must be a positive number");
    m_focal = (b.lo + b.hi) * 0.5;
    double radius = 0.5 * hd::length(b.hi - b.lo);
    if (radius == 0) radius = 0.5; // vtkRenderer::ResetCamera does the same for empty bounds
    const double angle = radians(o.viewAngle);
    const double distance = radius / std::sin(angle * 0.5) / o.dolly;

    Vec3d offset{0, 0, distance}; // position - focal point
    Vec3d up{0, 1, 0};
    offset = rotate(offset, up, radians(o.azimuth));
    const Vec3d forward0 = hd::normalize(offset * -1.0);
    const Vec3d right0 = hd::normalize(hd::cross(forward0, up));
    // vtkCamera::Elevation rotates about -right; carrying view-up along matches
    // Elevation followed by OrthogonalizeViewUp, and stays defined at +-90 degrees.
    const Vec3d axis = right0 * -1.0;
    offset = rotate(offset, axis, radians(o.elevation));
    up = rotate(up, axis, radians(o.elevation));

    m_position = m_focal + offset;
    m_forward = hd::normalize(offset * -1.0);
    m_right = hd::normalize(hd::cross(m_forward, up));
    m_up = hd::cross(m_right, m_forward);
    if (m_parallel) {
        const double parallelScale = radius / o.zoom; // half the viewport height, world units
        m_pixel = 2.0 * parallelScale / double(m_height);
    } else {
        const double halfAngle = 0.5 * angle / o.zoom;
        m_pixel = 2.0 * std::tan(halfAngle) / double(m_height);
    }
}

bool Camera::project(const hd::Vec3d& world, double& px, double& py) const
{
    const Vec3d v = world - m_position;
    double sx = hd::dot(v, m_right), sy = hd::dot(v, m_up);
    if (!m_parallel) {
        const double z = hd::dot(v, m_forward);
        if (z <= 1e-9 * (1.0 + hd::length(v))) return false;
        sx /= z;
        sy /= z;
    }
    px = sx / m_pixel + 0.5 * m_width;
    py = 0.5 * m_height - sy / m_pixel;
    return true;
}

} // namespace vx::stages
