/// @file stages/transfer_function.hpp
/// @brief Transfer functions: built-in presets and ParaView preset JSON, evaluated as
///        ParaView/VTK evaluate them. Host compilers only.
///
/// A TransferFunction lives on a normalized domain [0, 1]; the renderer maps the data's value
/// range (or --tf-range) onto it. ParaView presets store RGBPoints/Points in their own range,
/// which ParaView rescales to the data range when a preset is applied; we do the same.
#pragma once

#include <array>
#include <string>
#include <string_view>
#include <vector>

namespace vx::stages {

enum class ColorSpace { RGB, Lab, Diverging, HSV };

struct ColorPoint {
    double x;        ///< normalized position in [0, 1]
    double r, g, b;  ///< in [0, 1]
};

struct OpacityPoint {
    double x;                ///< normalized position in [0, 1]
    double a;                ///< opacity in [0, 1] per --opacity-unit distance
    double midpoint = 0.5;   ///< vtkPiecewiseFunction midpoint, in (0, 1)
    double sharpness = 0.0;  ///< vtkPiecewiseFunction sharpness, in [0, 1]
};

struct TransferFunction {
    std::string name;
    ColorSpace colorSpace = ColorSpace::RGB;
    std::vector<ColorPoint> colors;    ///< sorted by x, at least one point
    std::vector<OpacityPoint> opacity; ///< sorted by x, at least one point
    /// HSV only: interpolate hue the short way round (VTK's HSVWrap). ParaView applies presets
    /// with it off unless the preset sets "HSVWrap", so it defaults to off here too.
    bool hsvWrap = false;

    /// Color at normalized x (clamped to [0, 1]), interpolated in colorSpace as
    /// vtkColorTransferFunction does (RGB, CIELAB, Moreland's diverging Msh, HSV).
    std::array<double, 3> color(double x) const;
    /// Opacity at normalized x (clamped), with vtkPiecewiseFunction's midpoint/sharpness rule.
    double alpha(double x) const;
};

/// Names of the built-in presets ("grayscale", "viridis", "cool-warm", ...). All built-ins
/// use a linear opacity ramp from 0 at the low end to 1 at the high end (ParaView's default).
std::vector<std::string> builtinTransferFunctionNames();

/// A built-in name, or a path to a ParaView preset JSON (a list of presets, the first used,
/// or a single preset object) with "RGBPoints" and optionally "Points" and "ColorSpace".
/// Without "Points" the opacity is a linear ramp 0 -> 1. RGBPoints and Points are each mapped
/// onto [0, 1] by their own first and last x, as ParaView's ApplyPreset rescales the color and
/// the opacity function separately; a single point (or zero x span) gives a constant.
/// Also read: "HSVWrap" and "UseLogScale" (positions normalized in log10, as ParaView does).
/// @throw vx::InputError naming the name/file and what is wrong (malformed JSON, odd counts,
///        values outside [0, 1], unsorted points, missing file).
TransferFunction loadTransferFunction(std::string_view nameOrPath);

/// The preset JSON text itself, as loadTransferFunction reads it from a file; label names it in
/// messages (and gives the name when the preset has none). Every point it returns is finite,
/// inside [0, 1] and sorted. @throw vx::InputError as loadTransferFunction.
TransferFunction parseTransferFunction(std::string_view jsonText, std::string_view label);

} // namespace vx::stages
