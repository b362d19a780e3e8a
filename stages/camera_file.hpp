/// @file stages/camera_file.hpp
/// @brief ParaView camera files (.pvcc, the XML that "Save Camera" writes) read into a
///        SavedCamera. Host compilers only.
///
/// The file is a PVCameraConfiguration element holding one RenderView Proxy whose Property
/// elements carry Element index/value pairs. CameraPosition, CameraFocalPoint and CameraViewUp
/// (three numbers each) are required; CameraViewAngle, CameraParallelScale and
/// CameraParallelProjection (one each) are read when present; other properties
/// (CenterOfRotation, RotationFactor) do not change the image and are ignored.
#pragma once

#include <string>
#include <string_view>

#include "stages/camera.hpp"

namespace vx::stages {

/// @throw vx::InputError naming the file: not a regular file, larger than 1 MiB, not XML (with
///        expat's line and reason), another root element, a required property missing or given
///        twice, a value that is not a finite number, an element index outside the property.
SavedCamera readCameraFile(const std::string& path);

/// The file's text itself; label names it in messages and becomes SavedCamera::source.
SavedCamera parseCameraFile(std::string_view xml, const std::string& label);

} // namespace vx::stages
