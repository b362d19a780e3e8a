/// @file tests/stages/test_transfer_function.cpp
/// @brief Transfer functions: built-ins, VTK's evaluation rules and ParaView preset parsing.
///
/// Reference values marked "VTK 9.1" come from vtkPiecewiseFunction::GetValue and
/// vtkColorTransferFunction::GetColor of Debian's python3-vtk9 on the same points.
#include "stages/transfer_function.hpp"

#include "pipeline/error.hpp"

#include <doctest/doctest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <exception>
#include <string>
#include <vector>

#ifndef VX_TEST_SOURCE_DIR
#  error "VX_TEST_SOURCE_DIR must name the tests/ folder"
#endif

using vx::stages::ColorPoint;
using vx::stages::ColorSpace;
using vx::stages::OpacityPoint;
using vx::stages::TransferFunction;
using vx::stages::loadTransferFunction;

namespace {

std::string preset(const char* file)
{
    return std::string(VX_TEST_SOURCE_DIR "/stages/presets/") + file;
}

void checkColor(const std::array<double, 3>& actual, const std::array<double, 3>& expected, double eps)
{
    CHECK(std::abs(actual[0] - expected[0]) <= eps);
    CHECK(std::abs(actual[1] - expected[1]) <= eps);
    CHECK(std::abs(actual[2] - expected[2]) <= eps);
}

TransferFunction twoPoint(ColorSpace space, std::array<double, 3> from, std::array<double, 3> to, bool hsvWrap = false)
{
    TransferFunction tf;
    tf.colorSpace = space;
    tf.hsvWrap = hsvWrap;
    tf.colors = {{0.0, from[0], from[1], from[2]}, {1.0, to[0], to[1], to[2]}};
    tf.opacity = {{0.0, 0.0}, {1.0, 1.0}};
    return tf;
}

TransferFunction opacityOnly(std::vector<OpacityPoint> points)
{
    TransferFunction tf;
    tf.colors = {{0.0, 0.0, 0.0, 0.0}, {1.0, 1.0, 1.0, 1.0}};
    tf.opacity = std::move(points);
    return tf;
}

/// The InputError message of parsing preset text (empty when it loads).
std::string loadErrorOfText(const std::string& text)
{
    try {
        vx::stages::parseTransferFunction(text, "text.json");
    } catch (const vx::InputError& e) {
        return e.what();
    }
    return {};
}

/// The InputError message of loading `file`; fails the test if nothing or another type is thrown.
std::string loadError(const std::string& file)
{
    try {
        loadTransferFunction(file);
    } catch (const vx::InputError& e) {
        return e.what();
    } catch (const std::exception& e) {
        FAIL("expected vx::InputError, got: " << e.what());
    }
    FAIL("expected vx::InputError for " << file);
    return {};
}

} // namespace

//! Every advertised built-in loads, spans [0, 1] with a linear opacity ramp, and has the end colors
//! of the map it is named after.
TEST_CASE("The built-in transfer functions load with their documented end points")
{
    const std::vector<std::string> names = vx::stages::builtinTransferFunctionNames();
    for (const char* required : {"grayscale", "viridis", "cool-warm"}) {
        CHECK(std::find(names.begin(), names.end(), required) != names.end());
    }
    for (const std::string& name : names) {
        CAPTURE(name);
        const TransferFunction tf = loadTransferFunction(name);
        CHECK(tf.name == name);
        REQUIRE(tf.colors.size() >= 2);
        CHECK(tf.colors.front().x == 0.0);
        CHECK(tf.colors.back().x == 1.0);
        CHECK(std::is_sorted(tf.colors.begin(), tf.colors.end(),
                             [](const ColorPoint& a, const ColorPoint& b) { return a.x < b.x; }));
        CHECK(tf.alpha(0.0) == 0.0);
        CHECK(tf.alpha(1.0) == 1.0);
        CHECK(tf.alpha(0.25) == 0.25);
    }

    const TransferFunction gray = loadTransferFunction("grayscale");
    CHECK(gray.colorSpace == ColorSpace::RGB);
    checkColor(gray.color(0.0), {0.0, 0.0, 0.0}, 0.0);
    checkColor(gray.color(1.0), {1.0, 1.0, 1.0}, 0.0);
    checkColor(gray.color(0.25), {0.25, 0.25, 0.25}, 1e-15);

    // matplotlib's first and last viridis samples.
    const TransferFunction viridis = loadTransferFunction("viridis");
    CHECK(viridis.colors.size() == 256);
    checkColor(viridis.color(0.0), {0.267004, 0.004874, 0.329415}, 0.0);
    checkColor(viridis.color(1.0), {0.993248, 0.906157, 0.143936}, 1e-15);
    checkColor(viridis.color(128.0 / 255.0), {0.127568, 0.566949, 0.550556}, 1e-12);

    const TransferFunction coolWarm = loadTransferFunction("cool-warm");
    CHECK(coolWarm.colorSpace == ColorSpace::Diverging);
    checkColor(coolWarm.color(0.0), {0.23137254902, 0.298039215686, 0.752941176471}, 0.0);
}

//! Pins the hand-derived consequences of vtkPiecewiseFunction's rule: the midpoint is where the
//! value is half-way, sharpness 0 is linear on either side of it, sharpness 1 is a step.
TEST_CASE("Opacity midpoint and sharpness follow vtkPiecewiseFunction")
{
    SUBCASE("a linear ramp is linear")
    {
        const TransferFunction tf = opacityOnly({{0.0, 0.0, 0.5, 0.0}, {1.0, 1.0, 0.5, 0.0}});
        CHECK(tf.alpha(0.25) == 0.25);
        CHECK(tf.alpha(0.5) == 0.5);
        CHECK(tf.alpha(0.9) == doctest::Approx(0.9));
    }
    SUBCASE("midpoint 0.25 with sharpness 0 reaches half-way at x = 0.25")
    {
        // s < m: 0.5 s / m; s >= m: 0.5 + 0.5 (s - m) / (1 - m).
        const TransferFunction tf = opacityOnly({{0.0, 0.0, 0.25, 0.0}, {1.0, 1.0, 0.5, 0.0}});
        CHECK(tf.alpha(0.25) == 0.5);
        CHECK(tf.alpha(0.125) == 0.25);
        CHECK(tf.alpha(0.625) == 0.75);
    }
    SUBCASE("sharpness 1 is a step at the midpoint")
    {
        const TransferFunction tf = opacityOnly({{0.0, 0.0, 0.5, 1.0}, {1.0, 1.0, 0.5, 0.0}});
        CHECK(tf.alpha(0.49) == 0.0);
        CHECK(tf.alpha(0.5) == 1.0);
        CHECK(tf.alpha(0.51) == 1.0);
    }
    SUBCASE("intermediate sharpness uses the sharpened Hermite curve (VTK 9.1 values)")
    {
        const TransferFunction rising = opacityOnly({{0.0, 0.0, 0.5, 0.5}, {1.0, 1.0, 0.5, 0.0}});
        CHECK(rising.alpha(0.25) == doctest::Approx(0.0039973258972167969).epsilon(1e-12));
        CHECK(rising.alpha(0.4) == doctest::Approx(0.089054003962314804).epsilon(1e-12));
        CHECK(rising.alpha(0.5) == doctest::Approx(0.5).epsilon(1e-12));
        CHECK(rising.alpha(0.6) == doctest::Approx(0.91094599603768522).epsilon(1e-12));

        const TransferFunction falling = opacityOnly({{0.0, 0.9, 0.7, 0.3}, {1.0, 0.1, 0.5, 0.0}});
        CHECK(falling.alpha(0.2) == doctest::Approx(0.89812613520524831).epsilon(1e-12));
        CHECK(falling.alpha(0.5) == doctest::Approx(0.81597515223035211).epsilon(1e-12));
        CHECK(falling.alpha(0.7) == doctest::Approx(0.5).epsilon(1e-12));
        CHECK(falling.alpha(0.8) == doctest::Approx(0.16186952079346525).epsilon(1e-12));
    }
    SUBCASE("the segment's left point controls it, and midpoints at 0 or 1 stay finite")
    {
        const TransferFunction tf =
            opacityOnly({{0.0, 0.0, 0.0, 0.0}, {0.5, 1.0, 1.0, 0.0}, {1.0, 0.0, 0.5, 0.0}});
        for (double x = 0.0; x <= 1.0; x += 0.05) {
            CAPTURE(x);
            const double a = tf.alpha(x);
            CHECK(std::isfinite(a));
            CHECK(a >= 0.0);
            CHECK(a <= 1.0);
        }
    }
}

//! Values outside [0, 1], and opacity points that do not cover it, take the end values
//! (ParaView's Clamping on); NaN maps like 0.
TEST_CASE("Evaluation clamps outside the end points")
{
    const TransferFunction tf = loadTransferFunction("viridis");
    checkColor(tf.color(-0.5), tf.color(0.0), 0.0);
    checkColor(tf.color(7.0), tf.color(1.0), 0.0);
    checkColor(tf.color(std::nan("")), tf.color(0.0), 0.0);
    CHECK(tf.alpha(-1.0) == 0.0);
    CHECK(tf.alpha(2.0) == 1.0);

    const TransferFunction partial = opacityOnly({{0.2, 0.3, 0.5, 0.0}, {0.8, 0.7, 0.5, 0.0}});
    CHECK(partial.alpha(0.1) == 0.3);
    CHECK(partial.alpha(0.9) == 0.7);
    CHECK(partial.alpha(0.5) == doctest::Approx(0.5));
}

//! The color spaces reproduce vtkColorTransferFunction, including Moreland's diverging white
//! midpoint and VTK's HSV wrap switch.
TEST_CASE("Color interpolation matches vtkColorTransferFunction in every color space")
{
    constexpr double eps = 1e-12;
    SUBCASE("Diverging cool-warm passes near ParaView's (0.865, 0.865, 0.865) midpoint")
    {
        const TransferFunction tf = loadTransferFunction("cool-warm");
        checkColor(tf.color(0.5), {0.865, 0.865, 0.865}, 0.01);
        // VTK 9.1
        checkColor(tf.color(0.25), {0.55331794420040736, 0.68863460499313878, 0.99518792905482989}, eps);
        checkColor(tf.color(0.5), {0.8653951965183807, 0.86541021006988728, 0.8653955608359496}, eps);
        checkColor(tf.color(0.75), {0.95841763089312904, 0.60311640303784653, 0.48168531157809574}, eps);
        // At a node VTK still interpolates (s = 1) and the Lab round trip moves the color slightly.
        checkColor(tf.color(1.0), {0.70588004604650501, 0.015812702959957629, 0.14902073375592256}, eps);
    }
    SUBCASE("Lab goes through CIELAB with VTK's sRGB and D65 constants")
    {
        const TransferFunction gray = twoPoint(ColorSpace::Lab, {0, 0, 0}, {1, 1, 1});
        checkColor(gray.color(0.5), {0.46632984583883791, 0.4663383498081351, 0.4663300521954365}, eps);
        const TransferFunction blueRed = twoPoint(ColorSpace::Lab, {0, 0, 1}, {1, 0, 0});
        checkColor(blueRed.color(0.3), {0.65119002283424843, 0.0, 0.71668339449874907}, eps);
    }
    SUBCASE("HSV goes the short way round only with hsvWrap")
    {
        const TransferFunction wrapped = twoPoint(ColorSpace::HSV, {1, 0, 0}, {0, 0, 1}, true);
        checkColor(wrapped.color(0.5), {1.0, 0.0, 1.0}, eps);
        const TransferFunction direct = twoPoint(ColorSpace::HSV, {1, 0, 0}, {0, 0, 1}, false);
        checkColor(direct.color(0.5), {0.0, 1.0, 0.0}, eps);

        const TransferFunction wrapped2 = twoPoint(ColorSpace::HSV, {0.9, 0.2, 0.1}, {0.3, 0.1, 0.8}, true);
        checkColor(wrapped2.color(0.3), {0.87, 0.1002916666666667, 0.42879218750000037}, eps);
        const TransferFunction direct2 = twoPoint(ColorSpace::HSV, {0.9, 0.2, 0.1}, {0.3, 0.1, 0.8}, false);
        checkColor(direct2.color(0.3), {0.58273385416666668, 0.87, 0.1002916666666667}, eps);
    }
    SUBCASE("RGB is componentwise linear")
    {
        const TransferFunction tf = twoPoint(ColorSpace::RGB, {0.2, 0.4, 0.6}, {0.6, 0.4, 0.2});
        checkColor(tf.color(0.25), {0.3, 0.4, 0.5}, 1e-15);
    }
}

//! A ParaView export (a list of presets) gives the preset FILE:NAME names, its x range
//! normalized to [0, 1]; a list of several without a name is refused, listing the names.
TEST_CASE("A preset of a list is picked by name, normalized")
{
    const TransferFunction tf = loadTransferFunction(preset("list.json") + ":Blue White Red");
    CHECK(tf.name == "Blue White Red");
    CHECK(tf.colorSpace == ColorSpace::Lab);
    REQUIRE(tf.colors.size() == 3);
    CHECK(tf.colors[0].x == 0.0);
    CHECK(tf.colors[1].x == 0.25);
    CHECK(tf.colors[2].x == 1.0);
    checkColor(tf.color(0.0), {0.0, 0.0, 1.0}, 0.0);
    checkColor(tf.color(0.25), {1.0, 1.0, 1.0}, 1e-3);
    // No Points: a linear ramp over the same [0, 1].
    REQUIRE(tf.opacity.size() == 2);
    CHECK(tf.alpha(0.25) == 0.25);
}

//! A single preset object with Points: opacity with midpoints and sharpness over the same span.
TEST_CASE("A single-object ParaView preset with Points loads its opacity function")
{
    const TransferFunction tf = loadTransferFunction(preset("single_with_points.json"));
    CHECK(tf.name == "Cool to Warm with opacity");
    CHECK(tf.colorSpace == ColorSpace::Diverging);
    checkColor(tf.color(0.5), {0.865, 0.865, 0.865}, 0.01);
    REQUIRE(tf.opacity.size() == 3);
    CHECK(tf.opacity[1].x == 0.5);
    CHECK(tf.opacity[0].midpoint == 0.25);
    CHECK(tf.opacity[1].sharpness == 1.0);
    CHECK(tf.alpha(0.0625) == 0.125); // below the first segment's midpoint 0.25
    CHECK(tf.alpha(0.125) == 0.25);   // at it: half-way between 0 and 0.5
    CHECK(tf.alpha(0.74) == 0.5);     // second segment is a step at its midpoint
    CHECK(tf.alpha(0.75) == 1.0);
    CHECK(tf.alpha(1.0) == 1.0);
}

//! Pins the documented choice: Points are normalized by their own x range, as ParaView rescales
//! the opacity function separately from the colors; one point is a constant.
TEST_CASE("Preset Points use their own range and a single point is constant")
{
    const TransferFunction narrow = loadTransferFunction(preset("points_own_range.json"));
    REQUIRE(narrow.opacity.size() == 2);
    CHECK(narrow.opacity.front().x == 0.0);
    CHECK(narrow.opacity.back().x == 1.0);
    CHECK(narrow.alpha(0.5) == 0.5);

    const TransferFunction constant = loadTransferFunction(preset("constant.json"));
    CHECK(constant.name == "constant"); // no Name: the file's stem
    for (double x : {-1.0, 0.0, 0.3, 1.0, 2.0}) {
        CAPTURE(x);
        checkColor(constant.color(x), {0.1, 0.2, 0.3}, 1e-15);
        CHECK(constant.alpha(x) == doctest::Approx(0.3).epsilon(1e-15));
    }
}

//! Every malformed preset is an InputError whose single-line message names the file and the problem.
TEST_CASE("Invalid presets are rejected with a one-line InputError naming the file")
{
    struct Case {
        const char* file;
        const char* problem;
    };
    const Case cases[] = {
        {"malformed.json", "malformed JSON"},
        {"odd_count.json", "RGBPoints has 7 numbers, need a multiple of 4"},
        {"out_of_range.json", "green of point 1"},
        {"unsorted.json", "not sorted"},
        {"bad_midpoint.json", "midpoint of point 0"},
        {"list.json", "holds 2 presets, pick one with " VX_TEST_SOURCE_DIR "/stages/presets/list.json:NAME: \"Blue White Red\", "
                      "\"Second preset, not used\""},
        {"list.json:Blue", "no preset named \"Blue\" among its 2 presets: \"Blue White Red\""},
        {"constant.json:Other", "holds one preset, \"\", not \"Other\""},
    };
    for (const Case& c : cases) {
        CAPTURE(c.file);
        const std::string message = loadError(preset(c.file));
        const std::string name(c.file);
        CHECK(message.find(preset(name.substr(0, name.find(".json") + 5).c_str()) + ": ") == 0);
        CHECK(message.find(c.problem) != std::string::npos);
        CHECK(message.find('\n') == std::string::npos);
    }
}

//! A name that is neither a built-in nor a file lists the built-ins, so a typo is easy to fix.
TEST_CASE("An unknown name is an InputError listing the built-ins")
{
    const std::string message = loadError("viridiss");
    CHECK(message.find("viridiss: no such file or built-in transfer function (built-ins: ") == 0);
    CHECK(message.find("grayscale") != std::string::npos);
    CHECK(message.find("cool-warm") != std::string::npos);
    CHECK(message.find("viridis") != std::string::npos);

    const std::string folder = loadError(VX_TEST_SOURCE_DIR "/stages/presets");
    CHECK(folder.find("not a regular file") != std::string::npos);
}

//! Many presets without a name: the first six names and how many more, on one line.
TEST_CASE("A long preset list without a name lists a few names and a count")
{
    std::string text = "[";
    for (int i = 0; i < 10; ++i) text += std::string(i ? "," : "") + "{\"Name\": \"p" + std::to_string(i) + "\", \"RGBPoints\": [0, 0, 0, 0]}";
    text += "]";
    std::string message;
    try {
        vx::stages::parseTransferFunction(text, "many.json");
    } catch (const vx::InputError& e) {
        message = e.what();
    }
    CHECK(message == "many.json: holds 10 presets, pick one with many.json:NAME: \"p0\", \"p1\", \"p2\", \"p3\", \"p4\", \"p5\", ... (4 more)");
    // Anything but presets in the list: refused whole, named by its place.
    message.clear();
    try {
        vx::stages::parseTransferFunction(R"([{"Name": "a", "RGBPoints": [0, 0, 0, 0]}, 3])", "mixed.json", "a");
    } catch (const vx::InputError& e) {
        message = e.what();
    }
    CHECK(message == "mixed.json: item 1 of the preset list is not a JSON object (a preset)");
    // The first preset of a repeated name wins, as ParaView's GetFirstPresetWithName.
    const std::string twice = R"([{"Name": "a", "RGBPoints": [0, 1, 0, 0]}, {"Name": "a", "RGBPoints": [0, 0, 1, 0]}])";
    checkColor(vx::stages::parseTransferFunction(twice, "twice.json", "a").color(0.5), {1, 0, 0}, 0);
}

//! ColorSpace Step: each point's color holds from just past the point before it up to and
//! including the point (vtkColorTransferFunction's VTK_CTF_STEP), no interpolation.
TEST_CASE("Step presets are piecewise constant as VTK_CTF_STEP")
{
    const TransferFunction tf = loadTransferFunction(preset("step_colorspace.json"));
    CHECK(tf.colorSpace == ColorSpace::Step);
    checkColor(tf.color(0.0), {0, 0, 0}, 0);
    checkColor(tf.color(1e-9), {1, 1, 1}, 0);
    checkColor(tf.color(0.5), {1, 1, 1}, 0);
    const TransferFunction three = vx::stages::parseTransferFunction(
        R"({"ColorSpace": "Step", "RGBPoints": [0, 1, 0, 0,  0.5, 0, 1, 0,  1, 0, 0, 1]})", "three.json");
    checkColor(three.color(0.25), {0, 1, 0}, 0);
    checkColor(three.color(0.5), {0, 1, 0}, 0);
    checkColor(three.color(0.5000001), {0, 0, 1}, 0);
    checkColor(three.color(2.0), {0, 0, 1}, 0);
}

//! Indexed presets color data values: each annotated value its palette color (k % palette
//! size), a value between annotations the nearest one's (the midpoint goes to the lower);
//! without annotations the integers of the range from its low end are the labels.
TEST_CASE("Indexed presets look up the nearest annotated value")
{
    const TransferFunction kaams = loadTransferFunction(preset("indexed.json"));
    CHECK(kaams.indexed());
    REQUIRE(kaams.annotations == std::vector<double>{0, 1});
    const TransferFunction tf = vx::stages::parseTransferFunction(
        R"({"Name": "labels", "IndexedColors": [1, 0, 0,  0, 1, 0], "Annotations": [5, "c", 0, "a", "1", "b", 5, "again"]})", "labels.json");
    REQUIRE(tf.annotations == std::vector<double>{5, 0, 1});
    const TransferFunction over = tf.overRange(0.0, 10.0);
    const auto at = [&](double v) { return over.color(v / 10.0); };
    checkColor(at(5), {1, 0, 0}, 0);   // annotation 0: palette 0
    checkColor(at(0), {0, 1, 0}, 0);   // annotation 1: palette 1
    checkColor(at(0.5), {0, 1, 0}, 0); // the midpoint: the lower label
    checkColor(at(0.51), {1, 0, 0}, 0); // annotation 2 wraps to palette 0
    checkColor(at(2.9), {1, 0, 0}, 0);
    checkColor(at(3.1), {1, 0, 0}, 0);
    checkColor(at(10), {1, 0, 0}, 0);
    CHECK(*tf.ownRange() == std::pair<double, double>{0, 5});

    const TransferFunction bare = vx::stages::parseTransferFunction(
        R"({"Name": "bare", "IndexedColors": [1, 0, 0,  0, 1, 0,  0, 0, 1]})", "bare.json");
    CHECK(!bare.ownRange());
    const TransferFunction ints = bare.overRange(-1.0, 3.0);
    checkColor(ints.color(0.0), {1, 0, 0}, 0);            // -1: palette 0
    checkColor(ints.color((1.4 + 1) / 4), {0, 0, 1}, 0);  // nearest 1: palette 2
    checkColor(ints.color(1.0), {0, 1, 0}, 0);            // 3: palette (3 + 1) % 3
    std::string message;
    try {
        bare.overRange(0.0, 5000.0);
    } catch (const vx::InputError& e) {
        message = e.what();
    }
    CHECK(message.find("bare.json: preset \"bare\" is indexed without Annotations") == 0);
    CHECK(message.find("more than 2048") != std::string::npos);
    const std::string badValue = loadErrorOfText(R"({"IndexedColors": [1, 0, 0], "Annotations": ["x", "y"]})");
    CHECK(badValue.find("Annotations[0] is not a finite number") != std::string::npos);
}

//! --tf-range preset: the preset's own range in data units, RGBPoints and Points together,
//! each at its own positions within it (ParaView applying a preset without rescaling).
TEST_CASE("A preset's own range keeps its points where the file put them")
{
    const TransferFunction hu = vx::stages::parseTransferFunction(
        R"({"Name": "ct", "RGBPoints": [-1000, 0, 0, 0,  3000, 1, 1, 1], "Points": [-500, 0, 0.5, 0,  1000, 1, 0.5, 0]})", "ct.json");
    REQUIRE(hu.ownRange());
    CHECK(*hu.ownRange() == std::pair<double, double>{-1000, 3000});
    const TransferFunction own = hu.onOwnRange();
    const auto x = [](double v) { return (v + 1000) / 4000; };
    CHECK(own.alpha(x(-600)) == 0.0);
    CHECK(own.alpha(x(250)) == doctest::Approx(0.5));
    CHECK(own.alpha(x(2000)) == 1.0);
    checkColor(own.color(x(1000)), {0.5, 0.5, 0.5}, 1e-12);
    // Built-ins and single points have no range of their own.
    CHECK(!loadTransferFunction("viridis").ownRange());
    CHECK(!vx::stages::parseTransferFunction(R"({"RGBPoints": [5, 0.1, 0.2, 0.3]})", "one.json").ownRange());
}
