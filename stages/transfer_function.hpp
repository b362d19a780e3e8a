/// @file stages/transfer_function.hpp
/// @brief Transfer functions: built-in presets and ParaView preset JSON, evaluated as
///        ParaView/VTK evaluate them. Host compilers only.
///
/// A TransferFunction lives on a normalized domain [0, 1]; the renderer maps the data's value
/// range (or --tf-range) onto it. ParaView presets store RGBPoints/Points in their own range,
/// which ParaView rescales to the data range when a preset is applied; we do the same, and
/// keep that range (ownRange) for "--tf-range preset", ParaView's "use preset range".
///
/// Indexed (categorical) presets color data values, not positions: each annotated value has
/// its color, and a sample takes the color of the nearest annotated value (overRange turns
/// them into piecewise-constant colors over a value range).
#pragma once

#include <array>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace vx::stages {

/// Step: piecewise-constant colors, each point's color held down to the point before it
/// (vtkColorTransferFunction's VTK_CTF_STEP: the color of the first point at or past x).
enum class ColorSpace { RGB, Lab, Diverging, HSV, Step };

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
    std::string source; ///< the file it came from (messages); empty for a built-in
    ColorSpace colorSpace = ColorSpace::RGB;
    std::vector<ColorPoint> colors;    ///< sorted by x, at least one point
    std::vector<OpacityPoint> opacity; ///< sorted by x, at least one point
    /// HSV only: interpolate hue the short way round (VTK's HSVWrap). ParaView applies presets
    /// with it off unless the preset sets "HSVWrap", so it defaults to off here too.
    bool hsvWrap = false;

    /// Indexed presets: the palette (IndexedColors) and the annotated values, in data units,
    /// in the preset's order; value k has palette color k % palette size, as ParaView's
    /// categorical lookup table. Without annotations the integers of the value range are the
    /// labels, from its low end up (a label volume's labels). `colors` holds these resolved
    /// over the annotations' span (or [0, 1]); overRange resolves them over the render's range.
    std::vector<std::array<double, 3>> palette;
    std::vector<double> annotations;

    /// Where the preset file put its points, in data units (positions normalized in log10
    /// when `logScale`): RGBPoints (or the annotations) and Points. Empty for the built-ins.
    struct Span {
        double lo = 0, hi = 1;
        bool log = false;
    };
    std::optional<Span> colorSpan, opacitySpan;

    /// Color at normalized x (clamped to [0, 1]), interpolated in colorSpace as
    /// vtkColorTransferFunction does (RGB, CIELAB, Moreland's diverging Msh, HSV).
    std::array<double, 3> color(double x) const;
    /// Opacity at normalized x (clamped), with vtkPiecewiseFunction's midpoint/sharpness rule.
    double alpha(double x) const;

    bool indexed() const noexcept { return !palette.empty(); }
    /// This function over the data values [lo, hi] (lo < hi): indexed presets get the Step colors
    /// of their nearest-value lookup there; others are returned unchanged.
    /// @throw vx::InputError for an indexed preset without annotations whose range holds more
    ///        integers than the renderer's table resolves (2048).
    TransferFunction overRange(double lo, double hi) const;
    /// The preset's own range in data units (RGBPoints and Points together, or the annotated
    /// values), or nullopt: a built-in, points at a single value, an indexed preset without
    /// annotations.
    std::optional<std::pair<double, double>> ownRange() const;
    /// Colors and opacity at their own positions within ownRange() (which must exist), as
    /// ParaView applies a preset without rescaling it.
    TransferFunction onOwnRange() const;
};

/// Names of the built-in presets ("grayscale", "viridis", "cool-warm", ...). All built-ins
/// use a linear opacity ramp from 0 at the low end to 1 at the high end (ParaView's default).
std::vector<std::string> builtinTransferFunctionNames();

/// What --tf names: a built-in, or a preset file and optionally the name of a preset in it
/// ("FILE:NAME"; the whole text is the file when it names one, else the text before the first
/// ':' whose prefix is a file).
struct TransferFunctionSpec {
    std::string builtin; ///< a built-in's name, or empty
    std::string file;    ///< the preset file, or empty
    std::string preset;  ///< the preset's Name within the file, or empty
};
TransferFunctionSpec splitTransferFunctionSpec(std::string_view text);

/// A built-in name, or a ParaView preset JSON file ("FILE" or "FILE:NAME"): a single preset
/// object, or a list of presets (ParaView's collection format) from which NAME picks the first
/// preset of that Name; a list of several needs a NAME. A preset has "RGBPoints", or
/// "IndexedColors" (and optionally "Annotations"), and optionally "Points" and "ColorSpace"
/// (RGB, Lab/CIELAB, Diverging, HSV, Step). Without "Points" the opacity is a linear ramp
/// 0 -> 1. RGBPoints and Points are each mapped onto [0, 1] by their own first and last x, as
/// ParaView's ApplyPreset rescales the color and the opacity function separately; a single
/// point (or zero x span) gives a constant.
/// Also read: "HSVWrap" and "UseLogScale" (positions normalized in log10, as ParaView does).
/// @throw vx::InputError naming the name/file and what is wrong (malformed JSON, odd counts,
///        values outside [0, 1], unsorted points, missing file, several presets and no name
///        (listing the names), no preset of that name).
TransferFunction loadTransferFunction(std::string_view spec);

/// The preset JSON text itself, as loadTransferFunction reads it from a file; label names it in
/// messages (and gives the name when the preset has none); presetName picks a preset of a list.
/// Every point it returns is finite, inside [0, 1] and sorted.
/// @throw vx::InputError as loadTransferFunction.
TransferFunction parseTransferFunction(std::string_view jsonText, std::string_view label, std::string_view presetName = {});

} // namespace vx::stages
