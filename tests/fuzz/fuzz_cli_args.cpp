// Fuzz target: the CLI's value parsers (tools/cli_values.hpp: "X,Y,Z", byte sizes, "LO,HI",
// dtype names), through CLI11 as the binary registers them, and what the renderer builds from
// them before reading a voxel:
// the camera (--width/--height/--azimuth/--elevation/--zoom/--ortho, on a volume placed by
// --dims/--spacing/--origin), its frame plan, and the transfer table over --tf-range.
#include <fuzzer/FuzzedDataProvider.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <string>
#include <vector>

#include "stages/camera.hpp"
#include "stages/frame_plan.hpp"
#include "stages/transfer_function.hpp"
#include "stages/transfer_table.hpp"
#include "storage/dtype.hpp"
#include "storage/volume_detail.hpp"
#include "tests/fuzz/fuzz_util.hpp"
#include "tools/cli_values.hpp"

namespace {

double anyDouble(FuzzedDataProvider& in)
{
    if (in.ConsumeBool()) return in.ConsumeFloatingPointInRange(-720.0, 720.0);
    const std::uint64_t bits = in.ConsumeIntegral<std::uint64_t>();
    double v = 0;
    std::memcpy(&v, &bits, sizeof v);
    return v;
}

} // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
{
    using namespace vx;
    FuzzedDataProvider in(data, size);
    const std::string dimsText = in.ConsumeRandomLengthString(40);
    const std::string spacingText = in.ConsumeRandomLengthString(60);
    const std::string originText = in.ConsumeRandomLengthString(60);
    const std::string bytesText = in.ConsumeRandomLengthString(30);
    const std::string rangeText = in.ConsumeRandomLengthString(60);
    const std::string dtypeText = in.ConsumeRandomLengthString(12);

    // The values as the subcommands register them; a refused text must fail the parse with
    // one non-empty line that names its option (what main prints).
    std::optional<storage::Index3> dimsIn;
    std::optional<storage::Vec3d> spacingIn, originIn;
    std::optional<std::pair<double, double>> range;
    std::uint64_t bytes = 0;
    std::optional<storage::DType> dtype;
    const auto parseOne = [](const char* name, auto&& add, const std::string& text) {
        CLI::App app{"fuzz", "voxstream"};
        add(&app);
        std::vector<std::string> args{std::string(name) + "=" + text}; // (a text may start with '-')
        try {
            app.parse(args);
        } catch (const CLI::ParseError& e) {
            const std::string m = e.what();
            VX_FUZZ_EXPECT(!m.empty() && m.find(name) != std::string::npos);
            VX_FUZZ_EXPECT(m.find('\n') == std::string::npos || text.find('\n') != std::string::npos);
        }
    };
    using storage::detail::kMaxCoordinate;
    using storage::detail::kMinSpacing;
    parseOne("--dims", [&](CLI::App* a) { cli::addParsed(a, "--dims", dimsIn, cli::parseIndex3, ""); }, dimsText);
    parseOne("--spacing", [&](CLI::App* a) {
        cli::addParsed(a, "--spacing", spacingIn, [](std::string_view t) { return cli::parseVec3(t, kMinSpacing, kMaxCoordinate); }, "");
    }, spacingText);
    parseOne("--origin", [&](CLI::App* a) {
        cli::addParsed(a, "--origin", originIn, [](std::string_view t) { return cli::parseVec3(t, -kMaxCoordinate, kMaxCoordinate); }, "");
    }, originText);
    parseOne("--memory", [&](CLI::App* a) { cli::addParsed(a, "--memory", bytes, cli::parseBytes, ""); }, bytesText);
    parseOne("--tf-range", [&](CLI::App* a) { cli::addParsed(a, "--tf-range", range, cli::parseRange, ""); }, rangeText);
    parseOne("--dtype", [&](CLI::App* a) { cli::addChoice(a, "--dtype", dtype, cli::dtypeNames(), "", cli::canonicalDType); }, dtypeText);
    // The parsers' own phrases quote the text printably: one line whatever the bytes.
    for (const std::string* t : {&dimsText, &spacingText, &bytesText, &rangeText}) {
        for (const std::string& why : {cli::parseIndex3(*t).error, cli::parseVec3(*t, 0, 1).error, cli::parseBytes(*t).error,
                                       cli::parseRange(*t).error})
            VX_FUZZ_EXPECT(why.find('\n') == std::string::npos);
    }
    if (dtype) VX_FUZZ_EXPECT(storage::parseDType(storage::dtypeName(*dtype)) == *dtype);

    storage::Index3 dims{8, 8, 8};
    storage::Vec3d spacing{1, 1, 1}, origin{0, 0, 0};
    if (dimsIn) {
        for (std::int64_t v : *dimsIn) VX_FUZZ_EXPECT(v >= 1 && v <= storage::kMaxVolumeAxis);
        // The plan below visits every brick (up to 16^3 of one voxel): keep the volume small.
        for (int a = 0; a < 3; ++a) dims[std::size_t(a)] = 1 + ((*dimsIn)[std::size_t(a)] - 1) % 16;
    }
    if (spacingIn) {
        for (double v : *spacingIn) VX_FUZZ_EXPECT(std::isfinite(v) && v > 0);
        spacing = *spacingIn;
    }
    if (originIn) {
        for (double v : *originIn) VX_FUZZ_EXPECT(std::isfinite(v));
        origin = *originIn;
    }
    if (range) VX_FUZZ_EXPECT(std::isfinite(range->first) && std::isfinite(range->second));

    stages::CameraOptions options;
    options.width = in.ConsumeIntegralInRange(1, 32768); // the renderer's limits (stages/render.cpp)
    options.height = in.ConsumeIntegralInRange(1, 32768);
    options.azimuth = anyDouble(in);
    options.elevation = anyDouble(in);
    options.zoom = in.ConsumeBool() ? in.ConsumeFloatingPointInRange(0.01, 100.0) : anyDouble(in);
    options.parallel = in.ConsumeBool();
    const int brick = in.ConsumeIntegralInRange(1, 16);
    fuzz::expectOnlyInputErrors([&] {
        const stages::VolumeGeometry g{dims, spacing, origin};
        const stages::Camera camera(g.bounds(), options);
        const stages::FramePlan plan = stages::planFrame(g, brick, camera);
        for (const stages::BrickTask& t : plan.bricks) {
            VX_FUZZ_EXPECT(0 <= t.px0 && t.px0 < t.px1 && t.px1 <= options.width);
            VX_FUZZ_EXPECT(0 <= t.py0 && t.py0 < t.py1 && t.py1 <= options.height);
        }
    });
    if (range && range->first < range->second) {
        fuzz::expectOnlyInputErrors([&] {
            const stages::TransferTable table(stages::loadTransferFunction("viridis"), range->first, range->second, 0.5, 256);
            for (float v : {-3.4e38f, -1.0f, 0.0f, 0.5f, 1.0f, 1e30f, 3.4e38f}) {
                const auto c = table.color(v);
                VX_FUZZ_EXPECT(std::isfinite(c[0]) && std::isfinite(c[1]) && std::isfinite(c[2]));
                (void)table.anyAlpha(v, v);
            }
        });
    }
    return 0;
}
