/// @file stages/camera.hpp
/// @brief ParaView's default camera and its azimuth/elevation/zoom/parallel controls.
///        Host compilers only.
///
/// Reset as ParaView does: looking down -z at the center of the bounds, view-up +y, 30 degree
/// vertical view angle, at the distance where the bounding sphere fits
/// (radius / sin(angle / 2)). Azimuth rotates the camera about the view-up through the focal
/// point, then elevation about the camera's right axis (view-up follows, as after
/// vtkCamera::OrthogonalizeViewUp). Zoom divides the view angle (perspective) or the
/// parallel scale (parallel projection, whose scale starts at the bounding-sphere radius).
#pragma once

#include "gpu/hd/raycast.hpp"
#include "gpu/hd/vec.hpp"

namespace vx::stages {

struct CameraOptions {
    int width = 512;
    int height = 512;
    double azimuth = 0;   ///< degrees
    double elevation = 0; ///< degrees
    double zoom = 1;
    bool parallel = false;
    double viewAngle = 30; ///< degrees, vertical
    double dolly = 1;      ///< > 1 moves the camera toward the focal point (distance / dolly), as vtkCamera::Dolly
};

struct Bounds {
    hd::Vec3d lo, hi; ///< world
};

class Camera {
public:
    Camera(const Bounds& bounds, const CameraOptions& options);

    const hd::Vec3d& position() const noexcept { return m_position; }
    const hd::Vec3d& focalPoint() const noexcept { return m_focal; }
    const hd::Vec3d& viewUp() const noexcept { return m_up; }
    const hd::Vec3d& direction() const noexcept { return m_forward; }
    int width() const noexcept { return m_width; }
    int height() const noexcept { return m_height; }
    bool parallel() const noexcept { return m_parallel; }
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
    double m_pixel = 0;
    int m_width, m_height;
    bool m_parallel;
};

} // namespace vx::stages
