// Fuzz target: the CLI's value parsers (storage::parseIndex3/parseVec3/parseDType,
// cli::parseBytes/parseDoubles) and what the renderer builds from them before reading a voxel:
// the camera (--width/--height/--azimuth/--elevation/--zoom/--ortho, on a volume placed by
// --dims/--spacing/--origin), its frame plan, and the transfer table over --tf-range.
#include <fuzzer/FuzzedDataProvider.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <string>

#include "stages/camera.hpp"
#include "stages/frame_plan.hpp"
#include "stages/transfer_function.hpp"
#include "stages/transfer_table.hpp"
#include "storage/dtype.hpp"
#include "tests/fuzz/fuzz_util.hpp"
#include "tools/cli_util.hpp"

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

    storage::Index3 dims{8, 8, 8};
    storage::Vec3d spacing{1, 1, 1}, origin{0, 0, 0};
    std::optional<std::array<double, 2>> range;
    fuzz::expectOnlyInputErrors([&] {
        const storage::Index3 d = storage::parseIndex3(dimsText, "--dims");
        for (std::int64_t v : d) VX_FUZZ_EXPECT(v >= 1 && v <= storage::kMaxVolumeAxis);
        // The plan below visits every brick (up to 16^3 of one voxel): keep the volume small.
        for (int a = 0; a < 3; ++a) dims[std::size_t(a)] = 1 + (d[std::size_t(a)] - 1) % 16;
    });
    fuzz::expectOnlyInputErrors([&] {
        spacing = storage::parseVec3(spacingText, "--spacing", true);
        for (double v : spacing) VX_FUZZ_EXPECT(std::isfinite(v) && v > 0);
    });
    fuzz::expectOnlyInputErrors([&] {
        origin = storage::parseVec3(originText, "--origin", false);
        for (double v : origin) VX_FUZZ_EXPECT(std::isfinite(v));
    });
    fuzz::expectOnlyInputErrors([&] { (void)cli::parseBytes(bytesText, "--memory"); });
    fuzz::expectOnlyInputErrors([&] { (void)storage::parseDType(dtypeText); });
    fuzz::expectOnlyInputErrors([&] {
        range = cli::parseDoubles<2>(rangeText, "--tf-range");
        for (double v : *range) VX_FUZZ_EXPECT(std::isfinite(v));
    });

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
    if (range && (*range)[0] < (*range)[1]) {
        fuzz::expectOnlyInputErrors([&] {
            const stages::TransferTable table(stages::loadTransferFunction("viridis"), (*range)[0], (*range)[1], 0.5, 256);
            for (float v : {-3.4e38f, -1.0f, 0.0f, 0.5f, 1.0f, 1e30f, 3.4e38f}) {
                const auto c = table.color(v);
                VX_FUZZ_EXPECT(std::isfinite(c[0]) && std::isfinite(c[1]) && std::isfinite(c[2]));
                (void)table.anyAlpha(v, v);
            }
        });
    }
    return 0;
}
