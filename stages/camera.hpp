/// @file stages/camera.hpp
/// @brief ParaView's camera: its reset, its toolbar views, its position/focal point/view-up, a
///        camera it saved (.pvcc), and its azimuth/elevation/roll/zoom/dolly. Host compilers only.
///
/// A camera is set up, then turned, in this order:
///  1. the starting camera: a saved camera (--camera), or a reset one: looking along a toolbar
///     direction (--view; default -z with view-up +y) at the center of the bounds, at the
///     distance where the bounding sphere fits (radius / sin(15 degrees): ParaView resets at its
///     30-degree view angle, whatever the view angle given), with the parallel scale at the
///     bounding-sphere radius, as vtkRenderer::ResetCamera; a view angle given then replaces
///     30 degrees without moving the camera (as setting ParaView's CameraViewAngle);
///  2. --position, --focal-point and --view-up replace that part of it, as setting ParaView's
///     CameraPosition, CameraFocalPoint and CameraViewUp does (no reset afterwards);
///  3. azimuth rotates the position about the view-up through the focal point (vtkCamera::Azimuth),
///     elevation about the camera's right axis, carrying the view-up along (vtkCamera::Elevation
///     followed by OrthogonalizeViewUp; defined at +-90 degrees too), roll turns the view-up
///     about the direction of projection (vtkCamera::Roll);
///  4. dolly divides the distance to the focal point (vtkCamera::Dolly), zoom divides the view
///     angle (perspective) or the parallel scale (vtkCamera::Zoom).
/// The view angle is vertical, 30 degrees unless given (ParaView's default).
#pragma once

#include <optional>
#include <string>

#include "gpu/hd/raycast.hpp"
#include "gpu/hd/vec.hpp"

namespace vx::stages {

/// ParaView's "Set view direction to +X" and its five siblings: look along the axis (+x: from
/// the -x side toward +x), view-up +z for the x and y axes and +y for the z axis, then reset.
enum class ViewAxis { PlusX, MinusX, PlusY, MinusY, PlusZ, MinusZ };

/// A camera in world coordinates as ParaView saves it ("Save Camera", a .pvcc file).
struct SavedCamera {
    hd::Vec3d position{0, 0, 1}, focalPoint{0, 0, 0}, viewUp{0, 1, 0};
    double viewAngle = 30;               ///< degrees, vertical
    std::optional<double> parallelScale; ///< half the viewport height in world units (default: the reset one)
    bool parallel = false;
    std::string source; ///< where it came from (the file), for messages
};

struct CameraOptions {
    int width = 512;
    int height = 512;
    std::optional<SavedCamera> saved; ///< the starting camera instead of the reset one (--camera)
    std::optional<ViewAxis> view;     ///< direction of the reset camera (--view); excludes `saved`
    std::optional<hd::Vec3d> position, focalPoint, viewUp; ///< replace the starting camera's (world)
    double azimuth = 0;   ///< degrees
    double elevation = 0; ///< degrees
    double roll = 0;      ///< degrees
    double zoom = 1;
    bool parallel = false; ///< parallel projection (also when the saved camera is)
    std::optional<double> viewAngle; ///< degrees, vertical, in (0, 180); default the saved camera's, else 30
    double dolly = 1;      ///< > 1 moves the camera toward the focal point (distance / dolly), as vtkCamera::Dolly
};

struct Bounds {
    hd::Vec3d lo, hi; ///< world
};

class Camera {
public:
    /// @throw vx::InputError naming the option (or the saved camera's file) for values that
    ///        make no camera: position at the focal point, view-up along the view direction,
    ///        a zero view-up, non-finite or out-of-range numbers, --camera with --view.
    Camera(const Bounds& bounds, const CameraOptions& options);

    const hd::Vec3d& position() const noexcept { return m_position; }
    const hd::Vec3d& focalPoint() const noexcept { return m_focal; }
    const hd::Vec3d& viewUp() const noexcept { return m_up; }
    const hd::Vec3d& direction() const noexcept { return m_forward; }
    const hd::Vec3d& right() const noexcept { return m_right; }
    int width() const noexcept { return m_width; }
    int height() const noexcept { return m_height; }
    bool parallel() const noexcept { return m_parallel; }
    /// The vertical view angle in degrees and the parallel scale, after zoom (which divides the
    /// one the projection uses, as vtkCamera::Zoom).
    double viewAngle() const noexcept { return m_viewAngle; }
    double parallelScale() const noexcept { return m_parallelScale; }
    /// Size of one pixel: at unit distance (perspective) or in world units (parallel).
    double pixelSize() const noexcept { return m_pixel; }

    template <class T>
    hd::RayGen<T> rayGen() const
    {
        hd::RayGen<T> g;
        g.eye = hd::Vec3<T>::from(m_position);
        g.forward = hd::Vec3<T>::from(m_forward);
        g.right = hd::Vec3<T>::from(m_right);
        g.up = hd::Vec3<T>::from(m_up);
        g.pixel = T(m_pixel);
        g.width = m_width;
        g.height = m_height;
        g.parallel = m_parallel ? 1 : 0;
        return g;
    }

    /// Continuous pixel coordinates of a world point (pixel centers at integer + 0.5 ... as
    /// px = column + 0.5). Returns false when the point is not in front of the eye (perspective).
    bool project(const hd::Vec3d& world, double& px, double& py) const;

    /// Distance along the view direction (for front-to-back ordering).
    double depthOf(const hd::Vec3d& world) const { return hd::dot(world - m_position, m_forward); }

private:
    hd::Vec3d m_position, m_focal, m_up, m_forward, m_right;
    double m_pixel = 0, m_viewAngle = 30, m_parallelScale = 1;
    int m_width, m_height;
    bool m_parallel;
};

} // namespace vx::stages
