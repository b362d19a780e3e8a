#include "stages/camera.hpp"

#include <cmath>
#include <cstdio>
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

std::string text(const Vec3d& v)
{
    char buf[96];
    std::snprintf(buf, sizeof buf, "%.9g,%.9g,%.9g", v.x + 0.0, v.y + 0.0, v.z + 0.0); // (no "-0")
    return buf;
}

bool finite(const Vec3d& v) { return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z); }

/// Direction of projection and view-up of ParaView's toolbar views
/// (vtkSMRenderViewProxy::ResetActiveCameraToPositiveX and its siblings).
void axisView(ViewAxis axis, Vec3d& direction, Vec3d& up)
{
    switch (axis) {
    case ViewAxis::PlusX: direction = {1, 0, 0}, up = {0, 0, 1}; return;
    case ViewAxis::MinusX: direction = {-1, 0, 0}, up = {0, 0, 1}; return;
    case ViewAxis::PlusY: direction = {0, 1, 0}, up = {0, 0, 1}; return;
    case ViewAxis::MinusY: direction = {0, -1, 0}, up = {0, 0, 1}; return;
    case ViewAxis::PlusZ: direction = {0, 0, 1}, up = {0, 1, 0}; return;
    case ViewAxis::MinusZ: direction = {0, 0, -1}, up = {0, 1, 0}; return;
    }
}

} // namespace

Camera::Camera(const Bounds& b, const CameraOptions& o) : m_width(o.width), m_height(o.height), m_parallel(o.parallel)
{
    if (o.width < 1 || o.height < 1) throw InputError("image size must be at least 1x1");
    if (!(o.zoom > 0) || !std::isfinite(o.zoom)) throw InputError("--zoom must be a positive number");
    for (const auto& [degrees, name] : {std::pair{o.azimuth, "--azimuth"}, {o.elevation, "--elevation"}, {o.roll, "--roll"}})
        if (!std::isfinite(degrees)) throw InputError(std::string(name) + " must be a finite number of degrees");
    if (!(o.dolly > 0) || !std::isfinite(o.dolly)) throw InputError("--dolly must be a positive number");
    if (o.saved && o.view) throw InputError("--camera and --view exclude each other (each sets the starting camera)");
    const double angle = o.viewAngle.value_or(o.saved ? o.saved->viewAngle : 30.0);
    if (!(angle > 0 && angle < 180)) {
        char buf[64];
        std::snprintf(buf, sizeof buf, "%.9g", angle);
        throw InputError(std::string(o.viewAngle || !o.saved ? "--view-angle" : o.saved->source + ": CameraViewAngle") + " " + buf +
                         ": need a number of degrees in (0, 180)");
    }
    for (const auto& [given, name] : {std::pair{&o.position, "--position"}, {&o.focalPoint, "--focal-point"}, {&o.viewUp, "--view-up"}})
        if (*given && !finite(**given)) throw InputError(std::string(name) + " must be three finite numbers");

    // 1. The starting camera.
    double radius = 0.5 * hd::length(b.hi - b.lo);
    if (radius == 0) radius = 0.5; // vtkRenderer::ResetCamera does the same for empty bounds
    Vec3d position, focal, up;
    double parallelScale = radius;
    if (o.saved) {
        position = o.saved->position;
        focal = o.saved->focalPoint;
        up = o.saved->viewUp;
        if (o.saved->parallelScale) parallelScale = *o.saved->parallelScale;
    } else {
        Vec3d direction{0, 0, -1};
        axisView(o.view.value_or(ViewAxis::MinusZ), direction, up);
        focal = (b.lo + b.hi) * 0.5;
        // ParaView's reset fits at its own 30 degrees whatever CameraViewAngle was (it restores
        // the angle); a view angle given narrows or widens the fitted camera, as setting
        // CameraViewAngle after the reset does.
        position = focal - direction * (radius / std::sin(radians(30.0) * 0.5));
    }
    // 2. What the command line replaces.
    if (o.position) position = *o.position;
    if (o.focalPoint) focal = *o.focalPoint;
    if (o.viewUp) up = *o.viewUp;

    // Contradictions are named by what set them: the options if given, else the saved camera.
    Vec3d offset = position - focal; // focal point -> camera
    const double distance = hd::length(offset);
    if (!(distance > 1e-12 * (1.0 + hd::length(focal))) || !std::isfinite(distance)) {
        std::string where;
        if (o.position) where = "--position " + text(*o.position);
        if (o.focalPoint) where += (where.empty() ? "" : " and ") + std::string("--focal-point ") + text(*o.focalPoint);
        if (where.empty()) where = o.saved ? o.saved->source + ": CameraPosition and CameraFocalPoint" : "the reset camera";
        throw InputError(where + ": the camera position " + text(position) + " is the focal point " + text(focal) +
                         ", which leaves no view direction");
    }
    const double upLength = hd::length(up);
    const std::string upName = o.viewUp ? "--view-up " + text(*o.viewUp)
                               : o.saved ? o.saved->source + ": CameraViewUp " + text(o.saved->viewUp)
                                         : "the view-up " + text(up) + " of the reset camera";
    if (!(upLength > 0)) throw InputError(upName + ": the view-up must not be zero");
    up = up * (1.0 / upLength);
    const Vec3d direction0 = offset * (-1.0 / distance);
    if (hd::length(hd::cross(direction0, up)) < 1e-9)
        throw InputError(upName + " is parallel to the view direction " + text(direction0) + ": give a view-up across it");

    // 3. Turns, about the view-up as given (vtkCamera::Azimuth does not orthogonalize it first).
    offset = rotate(offset, up, radians(o.azimuth));
    const Vec3d forward0 = hd::normalize(offset * -1.0);
    const Vec3d right0 = hd::normalize(hd::cross(forward0, up));
    // vtkCamera::Elevation rotates about -right; carrying view-up along matches
    // Elevation followed by OrthogonalizeViewUp, and stays defined at +-90 degrees.
    const Vec3d axis = right0 * -1.0;
    offset = rotate(offset, axis, radians(o.elevation));
    up = rotate(up, axis, radians(o.elevation));
    m_forward = hd::normalize(offset * -1.0);
    up = rotate(up, m_forward, radians(o.roll));

    // 4. Dolly and zoom.
    m_focal = focal;
    m_position = m_focal + offset * (1.0 / o.dolly);
    m_right = hd::normalize(hd::cross(m_forward, up));
    m_up = hd::cross(m_right, m_forward);
    // vtkCamera::Zoom divides the one that the projection uses.
    m_viewAngle = m_parallel ? angle : angle / o.zoom;
    m_parallelScale = m_parallel ? parallelScale / o.zoom : parallelScale;
    if (!(m_parallelScale > 0) || !std::isfinite(m_parallelScale) || !finite(m_position))
        throw InputError("the camera is out of range (bounds or distances past the double range)");
    m_pixel = m_parallel ? 2.0 * m_parallelScale / double(m_height) : 2.0 * std::tan(0.5 * radians(m_viewAngle)) / double(m_height);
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
