/// @file stages/transfer_function.cpp
/// @brief Transfer-function evaluation with VTK's rules (vtkPiecewiseFunction for opacity,
///        vtkColorTransferFunction for color) and ParaView preset JSON (the built-ins are in
///        transfer_function_builtins.cpp).
///        Host compilers only.
#include "stages/transfer_function.hpp"
#include "stages/transfer_function_builtins.hpp"

#include "pipeline/error.hpp"
#include "storage/posix_file.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <limits>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <numbers>
#include <optional>

namespace vx::stages {
namespace {

using detail::builtinNames;
using detail::joinedBuiltinNames;
using detail::linearRamp;
using detail::makeBuiltin;

using Rgb = std::array<double, 3>;

// ---- color spaces ---------------------------------------------------------------------------
// The conversions of vtkMath (sRGB transfer curve, D65 white point, 2 degree observer), written
// operation for operation in VTK's order so that results agree with VTK to the last bits.

constexpr double kRefX = 0.9505;
constexpr double kRefY = 1.000;
constexpr double kRefZ = 1.089;

double srgbToLinear(double c)
{
    return c > 0.04045 ? std::pow((c + 0.055) / 1.055, 2.4) : c / 12.92;
}

double linearToSrgb(double c)
{
    return c > 0.0031308 ? 1.055 * std::pow(c, 1 / 2.4) - 0.055 : 12.92 * c;
}

Rgb rgbToXyz(const Rgb& rgb)
{
    const double r = srgbToLinear(rgb[0]);
    const double g = srgbToLinear(rgb[1]);
    const double b = srgbToLinear(rgb[2]);
    return {r * 0.4124 + g * 0.3576 + b * 0.1805,
            r * 0.2126 + g * 0.7152 + b * 0.0722,
            r * 0.0193 + g * 0.1192 + b * 0.9505};
}

/// Out-of-gamut results are clipped as VTK clips them: scaled down by the largest channel when
/// it exceeds 1, negatives set to 0.
Rgb xyzToRgb(const Rgb& xyz)
{
    double r = xyz[0] * 3.2406 + xyz[1] * -1.5372 + xyz[2] * -0.4986;
    double g = xyz[0] * -0.9689 + xyz[1] * 1.8758 + xyz[2] * 0.0415;
    double b = xyz[0] * 0.0557 + xyz[1] * -0.2040 + xyz[2] * 1.0570;
    r = linearToSrgb(r);
    g = linearToSrgb(g);
    b = linearToSrgb(b);
    const double maxVal = std::max({r, g, b});
    if (maxVal > 1.0) {
        r /= maxVal;
        g /= maxVal;
        b /= maxVal;
    }
    return {std::max(r, 0.0), std::max(g, 0.0), std::max(b, 0.0)};
}

double labForward(double v)
{
    return v > 0.008856 ? std::pow(v, 1.0 / 3.0) : (7.787 * v) + (16.0 / 116.0);
}

double labInverse(double v)
{
    return std::pow(v, 3.0) > 0.008856 ? std::pow(v, 3.0) : (v - 16.0 / 116.0) / 7.787;
}

Rgb xyzToLab(const Rgb& xyz)
{
    const double fx = labForward(xyz[0] / kRefX);
    const double fy = labForward(xyz[1] / kRefY);
    const double fz = labForward(xyz[2] / kRefZ);
    return {(116 * fy) - 16, 500 * (fx - fy), 200 * (fy - fz)};
}

Rgb labToXyz(const Rgb& lab)
{
    const double fy = (lab[0] + 16) / 116;
    const double fx = lab[1] / 500 + fy;
    const double fz = fy - lab[2] / 200;
    return {kRefX * labInverse(fx), kRefY * labInverse(fy), kRefZ * labInverse(fz)};
}

Rgb rgbToLab(const Rgb& rgb) { return xyzToLab(rgbToXyz(rgb)); }
Rgb labToRgb(const Rgb& lab) { return xyzToRgb(labToXyz(lab)); }

/// Hue, saturation and value all in [0, 1] (vtkMath::RGBToHSV).
Rgb rgbToHsv(const Rgb& rgb)
{
    constexpr double oneThird = 1.0 / 3.0;
    constexpr double oneSixth = 1.0 / 6.0;
    constexpr double twoThird = 2.0 / 3.0;
    const double r = rgb[0], g = rgb[1], b = rgb[2];
    double cmax = r, cmin = r;
    if (g > cmax) {
        cmax = g;
    } else if (g < cmin) {
        cmin = g;
    }
    if (b > cmax) {
        cmax = b;
    } else if (b < cmin) {
        cmin = b;
    }
    const double v = cmax;
    const double s = v > 0.0 ? (cmax - cmin) / cmax : 0.0;
    double h = 0.0;
    if (s > 0) {
        if (r == cmax) {
            h = oneSixth * (g - b) / (cmax - cmin);
        } else if (g == cmax) {
            h = oneThird + oneSixth * (b - r) / (cmax - cmin);
        } else {
            h = twoThird + oneSixth * (r - g) / (cmax - cmin);
        }
        if (h < 0.0) {
            h += 1.0;
        }
    }
    return {h, s, v};
}

Rgb hsvToRgb(const Rgb& hsv)
{
    constexpr double oneThird = 1.0 / 3.0;
    constexpr double oneSixth = 1.0 / 6.0;
    constexpr double twoThird = 2.0 / 3.0;
    constexpr double fiveSixth = 5.0 / 6.0;
    const double h = hsv[0], s = hsv[1], v = hsv[2];
    double r, g, b;
    if (h > oneSixth && h <= oneThird) { // green/red
        g = 1.0;
        r = (oneThird - h) / oneSixth;
        b = 0.0;
    } else if (h > oneThird && h <= 0.5) { // green/blue
        g = 1.0;
        b = (h - oneThird) / oneSixth;
        r = 0.0;
    } else if (h > 0.5 && h <= twoThird) { // blue/green
        b = 1.0;
        g = (twoThird - h) / oneSixth;
        r = 0.0;
    } else if (h > twoThird && h <= fiveSixth) { // blue/red
        b = 1.0;
        r = (h - twoThird) / oneSixth;
        g = 0.0;
    } else if (h > fiveSixth && h <= 1.0) { // red/blue
        r = 1.0;
        b = (1.0 - h) / oneSixth;
        g = 0.0;
    } else { // red/green
        r = 1.0;
        g = h / oneSixth;
        b = 0.0;
    }
    r = (s * r + (1.0 - s)) * v;
    g = (s * g + (1.0 - s)) * v;
    b = (s * b + (1.0 - s)) * v;
    return {r, g, b};
}

// Moreland's Msh: polar CIELAB (magnitude, saturation angle, hue angle), "Diverging Color
// Maps for Scientific Visualization" (2009), as vtkColorTransferFunction implements it.

Rgb labToMsh(const Rgb& lab)
{
    const double L = lab[0], a = lab[1], b = lab[2];
    const double m = std::sqrt(L * L + a * a + b * b);
    const double s = (m > 0.001) ? std::acos(L / m) : 0.0;
    const double h = (s > 0.001) ? std::atan2(b, a) : 0.0;
    return {m, s, h};
}

Rgb mshToLab(const Rgb& msh)
{
    const double m = msh[0], s = msh[1], h = msh[2];
    return {m * std::cos(s), m * std::sin(s) * std::cos(h), m * std::sin(s) * std::sin(h)};
}

/// The smallest angle between two orientations.
double angleDiff(double a1, double a2)
{
    constexpr double pi = std::numbers::pi;
    double adiff = a1 - a2;
    if (adiff < 0.0) {
        adiff = -adiff;
    }
    while (adiff >= 2.0 * pi) {
        adiff -= 2.0 * pi;
    }
    if (adiff > pi) {
        adiff = 2.0 * pi - adiff;
    }
    return adiff;
}

/// A hue for an unsaturated end point that keeps the perceptual change of the interpolation
/// from the saturated one close to constant.
double adjustHue(const Rgb& msh, double unsatM)
{
    if (msh[0] >= unsatM - 0.1) {
        return msh[2]; // the best we can do is hold hue constant
    }
    const double hueSpin = msh[1] * std::sqrt(unsatM * unsatM - msh[0] * msh[0]) / (msh[0] * std::sin(msh[1]));
    // Spin hue away from 0 except in purple hues.
    return msh[2] > -0.3 * std::numbers::pi ? msh[2] + hueSpin : msh[2] - hueSpin;
}

Rgb interpolateDiverging(double s, const Rgb& rgb1, const Rgb& rgb2)
{
    Rgb msh1 = labToMsh(rgbToLab(rgb1));
    Rgb msh2 = labToMsh(rgbToLab(rgb2));
    // Distinct saturated end points: put white in the middle by making one end white and
    // remapping s onto the half that remains.
    if (msh1[1] > 0.05 && msh2[1] > 0.05 && angleDiff(msh1[2], msh2[2]) > 0.33 * std::numbers::pi) {
        const double mMid = std::max(88.0, std::max(msh1[0], msh2[0]));
        if (s < 0.5) {
            msh2 = {mMid, 0.0, 0.0};
            s = 2.0 * s;
        } else {
            msh1 = {mMid, 0.0, 0.0};
            s = 2.0 * s - 1.0;
        }
    }
    // An unsaturated end has no meaningful hue: pick one that makes the hue interpolation sensible.
    if (msh1[1] < 0.05 && msh2[1] > 0.05) {
        msh1[2] = adjustHue(msh2, msh1[0]);
    } else if (msh2[1] < 0.05 && msh1[1] > 0.05) {
        msh2[2] = adjustHue(msh1, msh2[0]);
    }
    const Rgb msh = {(1 - s) * msh1[0] + s * msh2[0], (1 - s) * msh1[1] + s * msh2[1],
                     (1 - s) * msh1[2] + s * msh2[2]};
    return labToRgb(mshToLab(msh));
}

/// vtkColorTransferFunction's interpolation between two nodes for sharpness 0 (RGBPoints carry
/// no sharpness, so this is the only branch ParaView presets reach).
Rgb interpolateColor(ColorSpace space, bool hsvWrap, double s, const Rgb& rgb1, const Rgb& rgb2)
{
    switch (space) {
    case ColorSpace::RGB:
        return {(1 - s) * rgb1[0] + s * rgb2[0], (1 - s) * rgb1[1] + s * rgb2[1],
                (1 - s) * rgb1[2] + s * rgb2[2]};
    case ColorSpace::HSV: {
        Rgb hsv1 = rgbToHsv(rgb1);
        Rgb hsv2 = rgbToHsv(rgb2);
        // Wrapping goes the short way round the hue circle.
        if (hsvWrap && (hsv1[0] - hsv2[0] > 0.5 || hsv2[0] - hsv1[0] > 0.5)) {
            if (hsv1[0] > hsv2[0]) {
                hsv1[0] -= 1.0;
            } else {
                hsv2[0] -= 1.0;
            }
        }
        Rgb hsv = {(1 - s) * hsv1[0] + s * hsv2[0], (1 - s) * hsv1[1] + s * hsv2[1],
                   (1 - s) * hsv1[2] + s * hsv2[2]};
        if (hsv[0] < 0.0) {
            hsv[0] += 1.0;
        }
        return hsvToRgb(hsv);
    }
    case ColorSpace::Lab: {
        const Rgb lab1 = rgbToLab(rgb1);
        const Rgb lab2 = rgbToLab(rgb2);
        return labToRgb({(1 - s) * lab1[0] + s * lab2[0], (1 - s) * lab1[1] + s * lab2[1],
                         (1 - s) * lab1[2] + s * lab2[2]});
    }
    case ColorSpace::Diverging:
        return interpolateDiverging(s, rgb1, rgb2);
    case ColorSpace::Step: // no interpolation: the second node's color (VTK_CTF_STEP)
        return rgb2;
    }
    return rgb1;
}

/// vtkPiecewiseFunction between two nodes: midpoint remap, then step (sharpness > 0.99),
/// linear (< 0.01) or the sharpened Hermite curve, kept within [min(y1, y2), max(y1, y2)].
double interpolateOpacity(double x, const OpacityPoint& p1, const OpacityPoint& p2)
{
    // Move the midpoint away from the ends to avoid degenerate math, as VTK does.
    const double midpoint = std::clamp(p1.midpoint, 0.00001, 0.99999);
    const double sharpness = p1.sharpness;
    const double y1 = p1.a, y2 = p2.a;

    double s = (x - p1.x) / (p2.x - p1.x);
    if (s < midpoint) {
        s = 0.5 * s / midpoint;
    } else {
        s = 0.5 + 0.5 * (s - midpoint) / (1.0 - midpoint);
    }
    if (sharpness > 0.99) {
        return s < 0.5 ? y1 : y2;
    }
    if (sharpness < 0.01) {
        return (1 - s) * y1 + s * y2;
    }
    if (s < .5) {
        s = 0.5 * std::pow(s * 2, 1.0 + 10 * sharpness);
    } else if (s > .5) {
        s = 1.0 - 0.5 * std::pow((1.0 - s) * 2, 1 + 10 * sharpness);
    }
    const double ss = s * s;
    const double sss = ss * s;
    const double h1 = 2 * sss - 3 * ss + 1;
    const double h2 = -2 * sss + 3 * ss;
    const double h3 = sss - 2 * ss + s;
    const double h4 = sss - ss;
    const double t = (1.0 - sharpness) * (y2 - y1); // one slope for both end points
    const double value = h1 * y1 + h2 * y2 + h3 * t + h4 * t;
    return std::clamp(value, std::min(y1, y2), std::max(y1, y2));
}

/// NaN maps like 0: the struct has no NaN color and a NaN sample must not poison compositing.
double clampUnit(double x)
{
    if (!(x > 0.0)) {
        return 0.0;
    }
    return x > 1.0 ? 1.0 : x;
}

// ---- ParaView preset JSON -------------------------------------------------------------------

using Quad = std::array<double, 4>;
using nlohmann::json;


/// Messages must stay on one line: the CLI prints them as such.
std::string oneLine(std::string text)
{
    std::replace(text.begin(), text.end(), '\n', ' ');
    std::replace(text.begin(), text.end(), '\r', ' ');
    return text;
}

[[noreturn]] void fail(const std::string& label, const std::string& problem)
{
    throw InputError(label + ": " + problem);
}

bool readFlag(const json& preset, const char* key, const std::string& label)
{
    const auto it = preset.find(key);
    if (it == preset.end() || it->is_null()) {
        return false;
    }
    if (it->is_boolean()) {
        return it->get<bool>();
    }
    if (it->is_number()) {
        return it->get<double>() != 0.0;
    }
    fail(label, std::string(key) + " must be a boolean or 0/1");
}

/// An [x, a, b, c, ...] array as 4-tuples, x non-decreasing, every number finite.
std::vector<Quad> readQuads(const json& preset, const char* key, const std::string& label)
{
    const json& value = preset.at(key);
    if (!value.is_array()) {
        fail(label, std::string(key) + " must be an array of numbers");
    }
    if (value.size() % 4 != 0) {
        fail(label, std::string(key) + " has " + std::to_string(value.size()) + " numbers, need a multiple of 4");
    }
    if (value.empty()) {
        fail(label, std::string(key) + " is empty, need at least one point");
    }
    std::vector<Quad> quads(value.size() / 4);
    for (std::size_t i = 0; i < value.size(); ++i) {
        const json& element = value[i];
        if (!element.is_number()) {
            fail(label, std::string(key) + "[" + std::to_string(i) + "] is not a number");
        }
        const double v = element.get<double>();
        if (!std::isfinite(v)) {
            fail(label, std::string(key) + "[" + std::to_string(i) + "] is not a finite number");
        }
        quads[i / 4][i % 4] = v;
    }
    // Positions are normalized by their span (normalizeX): it must be a finite number, or the
    // last point would land at inf / inf = NaN (tests/hostile: x from -1e308 to 1e308).
    if (!std::isfinite(quads.back()[0] - quads.front()[0])) {
        fail(label, std::string(key) + " spans " + numberText(quads.front()[0]) + " .. " +
                        numberText(quads.back()[0]) + ", too wide a range to normalize");
    }
    for (std::size_t p = 1; p < quads.size(); ++p) {
        if (quads[p][0] < quads[p - 1][0]) {
            fail(label, std::string(key) + " is not sorted by x: point " + std::to_string(p) + " has x = " +
                            numberText(quads[p][0]) + " after x = " + numberText(quads[p - 1][0]));
        }
    }
    return quads;
}

void requireRange(const std::string& label, const char* key, const std::vector<Quad>& quads, int component,
                  const char* what, double lo, double hi)
{
    for (std::size_t p = 0; p < quads.size(); ++p) {
        const double v = quads[p][std::size_t(component)];
        if (v < lo || v > hi) {
            fail(label, std::string(key) + "[" + std::to_string(4 * p + std::size_t(component)) + "] (" + what +
                            " of point " + std::to_string(p) + ") is " + numberText(v) + ", need a value in [" +
                            numberText(lo) + ", " + numberText(hi) + "]");
        }
    }
}

/// Maps x onto [0, 1] by the tuples' own first and last x, as ParaView's vtkNormalize does when a
/// preset is applied with rescaling (log10 first when the preset says UseLogScale and the range
/// is positive). One point, or several at a single x, becomes a constant: the first point's
/// values at 0 and at 1. Returns the span the positions had, in data units.
TransferFunction::Span normalizeX(std::vector<Quad>& quads, bool logScale)
{
    double lo = quads.front()[0];
    double hi = quads.back()[0];
    const TransferFunction::Span span{lo, hi, logScale && lo > 0.0 && lo != hi};
    if (quads.size() == 1 || lo == hi) {
        const Quad first = quads.front();
        quads = {first, first};
        quads[0][0] = 0.0;
        quads[1][0] = 1.0;
        return span;
    }
    if (span.log) {
        for (Quad& q : quads) {
            q[0] = std::log10(q[0]);
        }
        lo = quads.front()[0];
        hi = quads.back()[0];
    }
    if (lo == 0.0 && hi == 1.0) {
        return span;
    }
    for (Quad& q : quads) {
        q[0] = (q[0] - lo) / (hi - lo);
    }
    return span;
}

ColorSpace parseColorSpace(const json& preset, const std::string& label)
{
    const auto it = preset.find("ColorSpace");
    if (it == preset.end() || it->is_null()) {
        return ColorSpace::RGB;
    }
    if (!it->is_string()) {
        fail(label, "ColorSpace must be a string");
    }
    std::string name = it->get<std::string>();
    std::string lower = name;
    std::transform(lower.begin(), lower.end(), lower.begin(), [](unsigned char c) { return char(std::tolower(c)); });
    if (lower == "rgb") {
        return ColorSpace::RGB;
    }
    if (lower == "lab" || lower == "cielab") {
        return ColorSpace::Lab;
    }
    if (lower == "diverging") {
        return ColorSpace::Diverging;
    }
    if (lower == "hsv") {
        return ColorSpace::HSV;
    }
    if (lower == "step") {
        return ColorSpace::Step;
    }
    fail(label, "ColorSpace \"" + oneLine(name) + "\" is not supported (supported: RGB, Lab, CIELAB, Diverging, HSV, Step)");
}

/// A preset's Name, or "" when it has none (or not as a string).
std::string presetName(const json& preset)
{
    if (!preset.is_object()) {
        return {};
    }
    const auto it = preset.find("Name");
    return it != preset.end() && it->is_string() ? it->get<std::string>() : std::string();
}

/// The names of a preset list for a message: the first few quoted, then how many more.
std::string listedNames(const json& list)
{
    constexpr std::size_t kShown = 6;
    std::string out;
    for (std::size_t i = 0; i < list.size() && i < kShown; ++i) {
        out += (i ? ", \"" : "\"") + printableText(oneLine(presetName(list[i]))) + "\"";
    }
    if (list.size() > kShown) {
        out += ", ... (" + std::to_string(list.size() - kShown) + " more)";
    }
    return out;
}

/// The preset `name` picks from a document: a single preset object, or a list of them
/// (ParaView's collection format), where several need a name and the first of that Name wins
/// (vtkSMTransferFunctionPresets::GetFirstPresetWithName).
const json& selectPreset(const json& document, const std::string& label, std::string_view name)
{
    if (!document.is_array()) {
        if (!document.is_object()) {
            fail(label, "expected a preset object or a list of presets");
        }
        if (!name.empty() && presetName(document) != name) {
            fail(label, "holds one preset, \"" + printableText(oneLine(presetName(document))) + "\", not \"" +
                            printableText(name) + "\"");
        }
        return document;
    }
    if (document.empty()) {
        fail(label, "the preset list is empty");
    }
    // (A list with anything but presets in it is not a collection ParaView wrote: refused
    // whole, so that names listed and names picked mean the same list.)
    for (std::size_t i = 0; i < document.size(); ++i) {
        if (!document[i].is_object()) {
            fail(label, "item " + std::to_string(i) + " of the preset list is not a JSON object (a preset)");
        }
    }
    if (name.empty()) {
        if (document.size() > 1) {
            fail(label, "holds " + std::to_string(document.size()) + " presets, pick one with " + label + ":NAME: " +
                            listedNames(document));
        }
        return document.front();
    }
    for (const json& preset : document) {
        if (presetName(preset) == name) {
            return preset;
        }
    }
    fail(label, "no preset named \"" + printableText(name) + "\" among its " + std::to_string(document.size()) +
                    " presets: " + listedNames(document));
}

/// IndexedColors: RGB triples in [0, 1].
std::vector<std::array<double, 3>> readPalette(const json& preset, const std::string& label)
{
    const json& value = preset.at("IndexedColors");
    if (!value.is_array() || value.empty() || value.size() % 3 != 0) {
        fail(label, "IndexedColors must be a non-empty array of R, G, B triples");
    }
    std::vector<std::array<double, 3>> palette(value.size() / 3);
    for (std::size_t i = 0; i < value.size(); ++i) {
        const double v = value[i].is_number() ? value[i].get<double>() : -1.0;
        if (!(v >= 0.0 && v <= 1.0)) {
            fail(label, "IndexedColors[" + std::to_string(i) + "] is not a number in [0, 1]");
        }
        palette[i / 3][i % 3] = v;
    }
    return palette;
}

/// Annotations: [value, text, value, text, ...]; the values (numbers, or text that is one),
/// each kept where it first appears (a repeated value changes only its text in ParaView).
std::vector<double> readAnnotations(const json& preset, const std::string& label)
{
    const auto it = preset.find("Annotations");
    if (it == preset.end() || it->is_null()) {
        return {};
    }
    if (!it->is_array() || it->size() % 2 != 0) {
        fail(label, "Annotations must be an array of value, text pairs");
    }
    std::vector<double> values;
    for (std::size_t i = 0; i < it->size(); i += 2) {
        const json& entry = (*it)[i];
        double v = std::numeric_limits<double>::quiet_NaN();
        if (entry.is_number()) {
            v = entry.get<double>();
        } else if (entry.is_string()) {
            const std::string& text = entry.get_ref<const std::string&>();
            const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
            if (text.empty() || ec != std::errc() || end != text.data() + text.size()) {
                v = std::numeric_limits<double>::quiet_NaN();
            }
        }
        if (!std::isfinite(v)) {
            fail(label, "Annotations[" + std::to_string(i) + "] is not a finite number (the values of a label volume)");
        }
        if (std::find(values.begin(), values.end(), v) == values.end()) {
            values.push_back(v);
        }
    }
    return values;
}

TransferFunction parsePreset(const json& document, const std::string& label, const std::filesystem::path& path,
                             std::string_view name)
{
    const json* preset = &selectPreset(document, label, name);

    TransferFunction tf;
    if (const auto it = preset->find("Name"); it != preset->end() && !it->is_null()) {
        if (!it->is_string()) {
            fail(label, "Name must be a string");
        }
        tf.name = it->get<std::string>();
    } else {
        tf.name = path.stem().string();
    }
    tf.colorSpace = parseColorSpace(*preset, label);
    // ParaView applies presets with HSVWrap off unless the preset asks for it.
    tf.hsvWrap = readFlag(*preset, "HSVWrap", label);
    const bool logScale = readFlag(*preset, "UseLogScale", label);

    // ParaView looks values up by category whenever a preset has IndexedColors
    // (InterpretValuesAsCategories), whatever else it holds.
    if (preset->contains("IndexedColors")) {
        tf.palette = readPalette(*preset, label);
        tf.annotations = readAnnotations(*preset, label);
        tf.source = label;
        const auto [lo, hi] = std::minmax_element(tf.annotations.begin(), tf.annotations.end());
        if (tf.annotations.size() >= 2) {
            tf.colorSpan = TransferFunction::Span{*lo, *hi, false};
        }
        // Resolved over the annotations' own span (overRange resolves it again for a render).
        const TransferFunction resolved =
            tf.annotations.size() >= 2 ? tf.overRange(*lo, *hi)
            : tf.annotations.size() == 1 ? tf.overRange(tf.annotations[0] - 0.5, tf.annotations[0] + 0.5)
                                         : tf.overRange(0.0, 1.0);
        tf.colors = resolved.colors;
        tf.colorSpace = ColorSpace::Step;
    } else {
        if (!preset->contains("RGBPoints")) {
            fail(label, "RGBPoints (or IndexedColors) is missing");
        }
        std::vector<Quad> rgbPoints = readQuads(*preset, "RGBPoints", label);
        requireRange(label, "RGBPoints", rgbPoints, 1, "red", 0.0, 1.0);
        requireRange(label, "RGBPoints", rgbPoints, 2, "green", 0.0, 1.0);
        requireRange(label, "RGBPoints", rgbPoints, 3, "blue", 0.0, 1.0);
        tf.colorSpan = normalizeX(rgbPoints, logScale);
        tf.colors.reserve(rgbPoints.size());
        for (const Quad& q : rgbPoints) {
            tf.colors.push_back({q[0], q[1], q[2], q[3]});
        }
    }

    if (const auto it = preset->find("Points"); it != preset->end() && !it->is_null()) {
        std::vector<Quad> points = readQuads(*preset, "Points", label);
        requireRange(label, "Points", points, 1, "opacity", 0.0, 1.0);
        requireRange(label, "Points", points, 2, "midpoint", 0.0, 1.0);
        requireRange(label, "Points", points, 3, "sharpness", 0.0, 1.0);
        // ParaView applies a preset's Points to the opacity function, which it normalizes by
        // the Points' own x range, separately from RGBPoints (vtkSMTransferFunctionProxy::
        // ApplyPreset): both then span the whole data range.
        tf.opacitySpan = normalizeX(points, logScale);
        tf.opacity.reserve(points.size());
        for (const Quad& q : points) {
            tf.opacity.push_back({q[0], q[1], std::clamp(q[2], 0.00001, 0.99999), q[3]});
        }
    } else {
        tf.opacity = linearRamp();
    }
    return tf;
}

/// Normalized position x of a span, in data units (through log10 where the span's positions are).
double spanValue(const TransferFunction::Span& span, double x)
{
    if (span.log) {
        return std::pow(10.0, std::log10(span.lo) + x * (std::log10(span.hi) - std::log10(span.lo)));
    }
    return span.lo + x * (span.hi - span.lo);
}

/// A data value's normalized position in [lo, hi] (log10 when `log`), clamped to [0, 1].
double rangePosition(double v, double lo, double hi, bool log)
{
    const double x = log ? (std::log10(v) - std::log10(lo)) / (std::log10(hi) - std::log10(lo)) : (v - lo) / (hi - lo);
    return std::clamp(x, 0.0, 1.0);
}

} // namespace

std::array<double, 3> TransferFunction::color(double x) const
{
    if (colors.empty()) {
        return {0.0, 0.0, 0.0};
    }
    x = clampUnit(x);
    // The first node at or after x, as VTK's "while (x > node.X) ++idx" finds it.
    const auto it = std::lower_bound(colors.begin(), colors.end(), x,
                                     [](const ColorPoint& p, double v) { return p.x < v; });
    if (it == colors.end()) {
        return {colors.back().r, colors.back().g, colors.back().b};
    }
    if (it == colors.begin()) {
        return {it->r, it->g, it->b};
    }
    const ColorPoint& p1 = *std::prev(it);
    const ColorPoint& p2 = *it;
    // RGBPoints have VTK's default midpoint 0.5 and sharpness 0: the midpoint remap is the
    // identity and the linear branch applies.
    const double s = (x - p1.x) / (p2.x - p1.x);
    return interpolateColor(colorSpace, hsvWrap, s, {p1.r, p1.g, p1.b}, {p2.r, p2.g, p2.b});
}

double TransferFunction::alpha(double x) const
{
    if (opacity.empty()) {
        return 0.0;
    }
    x = clampUnit(x);
    const auto it = std::lower_bound(opacity.begin(), opacity.end(), x,
                                     [](const OpacityPoint& p, double v) { return p.x < v; });
    if (it == opacity.end()) {
        return opacity.back().a;
    }
    if (it == opacity.begin()) {
        return it->a;
    }
    return interpolateOpacity(x, *std::prev(it), *it);
}

TransferFunction TransferFunction::overRange(double lo, double hi) const
{
    if (!indexed()) {
        return *this;
    }
    VX_CHECK(hi > lo);
    // Labels and their colors; without annotations, the integers of the range from its low end.
    std::vector<std::pair<double, std::array<double, 3>>> labels;
    if (annotations.empty()) {
        constexpr double kMaxLabels = 2048; // at least two entries each in the renderer's 4096-entry table
        const double first = std::floor(lo), last = std::ceil(hi);
        if (last - first + 1 > kMaxLabels) {
            throw InputError((source.empty() ? name : source) + ": preset \"" + name +
                             "\" is indexed without Annotations, so its colors go to the integers of the value range, and " +
                             numberText(lo) + " .. " + numberText(hi) + " holds " + numberText(last - first + 1) +
                             " of them, more than 2048 (add Annotations to the preset, or narrow --tf-range)");
        }
        for (double v = first; v <= last; v += 1.0) {
            labels.push_back({v, palette[std::size_t(v - first) % palette.size()]});
        }
    } else {
        for (std::size_t k = 0; k < annotations.size(); ++k) {
            labels.push_back({annotations[k], palette[k % palette.size()]});
        }
    }
    std::sort(labels.begin(), labels.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
    // Nearest-value lookup as Step colors: label k's color reaches up to the midpoint between
    // it and label k + 1 (a value exactly there takes the lower label); the last one holds on.
    TransferFunction out = *this;
    out.colorSpace = ColorSpace::Step;
    out.colors.clear();
    for (std::size_t k = 0; k < labels.size(); ++k) {
        const double edge = k + 1 < labels.size() ? 0.5 * (labels[k].first + labels[k + 1].first) : hi;
        const double x = (edge - lo) / (hi - lo);
        const auto& c = labels[k].second;
        if (x < 0.0 && k + 1 < labels.size()) {
            continue; // below the range: no value in it reaches this label
        }
        out.colors.push_back({std::clamp(x, 0.0, 1.0), c[0], c[1], c[2]});
        if (x >= 1.0) {
            break; // this label holds to the top of the range
        }
    }
    return out;
}

std::optional<std::pair<double, double>> TransferFunction::ownRange() const
{
    if (!colorSpan) {
        return std::nullopt;
    }
    double lo = colorSpan->lo, hi = colorSpan->hi;
    if (opacitySpan) {
        lo = std::min(lo, opacitySpan->lo);
        hi = std::max(hi, opacitySpan->hi);
    }
    if (!(hi > lo) || !std::isfinite(hi - lo)) {
        return std::nullopt;
    }
    return std::pair{lo, hi};
}

TransferFunction TransferFunction::onOwnRange() const
{
    const std::optional<std::pair<double, double>> range = ownRange();
    VX_CHECK(range.has_value());
    const double lo = range->first, hi = range->second; // (named, not bound: clang 14 captures no bindings)
    TransferFunction out = overRange(lo, hi);
    // Positions stay in log10 where the preset's were and the whole range allows it.
    const auto place = [&](double x, const Span& span) { return rangePosition(spanValue(span, x), lo, hi, span.log && lo > 0.0); };
    if (!indexed()) {
        for (ColorPoint& p : out.colors) {
            p.x = place(p.x, *colorSpan);
        }
    }
    // Without Points the ramp spans the colors' range.
    const Span opacityFrom = opacitySpan.value_or(*colorSpan);
    for (OpacityPoint& p : out.opacity) {
        p.x = place(p.x, opacityFrom);
    }
    return out;
}

std::vector<std::string> builtinTransferFunctionNames()
{
    return builtinNames();
}

TransferFunctionSpec splitTransferFunctionSpec(std::string_view text)
{
    TransferFunctionSpec spec;
    if (std::find(builtinNames().begin(), builtinNames().end(), text) != builtinNames().end()) {
        spec.builtin = std::string(text);
        return spec;
    }
    spec.file = std::string(text);
    std::error_code ec;
    if (text.empty() || std::filesystem::exists(std::filesystem::path(spec.file), ec)) {
        return spec;
    }
    // FILE:NAME, at the first ':' whose prefix is a file (a Name may hold ':' itself).
    for (std::size_t colon = text.find(':'); colon != std::string_view::npos; colon = text.find(':', colon + 1)) {
        const std::string prefix(text.substr(0, colon));
        if (!prefix.empty() && std::filesystem::is_regular_file(std::filesystem::path(prefix), ec)) {
            spec.file = prefix;
            spec.preset = std::string(text.substr(colon + 1));
            return spec;
        }
    }
    return spec;
}

TransferFunction loadTransferFunction(std::string_view text)
{
    const TransferFunctionSpec spec = splitTransferFunctionSpec(text);
    if (!spec.builtin.empty()) {
        return *makeBuiltin(spec.builtin);
    }
    const std::string& label = spec.file;
    if (label.empty()) {
        throw InputError("transfer function name is empty (built-ins: " + joinedBuiltinNames() + ")");
    }
    std::error_code ec;
    if (!std::filesystem::exists(std::filesystem::path(label), ec)) {
        fail(label, "no such file or built-in transfer function (built-ins: " + joinedBuiltinNames() + ")");
    }
    // ParaView presets are a few KiB (its whole preset library is under 1 MiB); refuse to
    // read a large file whole because its name was given as a transfer function.
    const std::string json = storage::posix::readSmallFile(label, 16u << 20, "larger than 16 MiB, not a transfer function preset");
    return parseTransferFunction(json, label, spec.preset);
}

TransferFunction parseTransferFunction(std::string_view jsonText, std::string_view label, std::string_view presetName)
{
    const std::string name(label);
    json document;
    try {
        document = json::parse(jsonText.begin(), jsonText.end());
    } catch (const json::exception& e) {
        fail(name, "malformed JSON: " + oneLine(e.what()));
    }
    try {
        TransferFunction tf = parsePreset(document, name, std::filesystem::path(name), presetName);
        tf.source = name;
        return tf;
    } catch (const json::exception& e) {
        fail(name, "bad preset: " + oneLine(e.what()));
    }
}

} // namespace vx::stages
