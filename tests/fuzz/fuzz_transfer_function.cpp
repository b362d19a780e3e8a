// Fuzz target: ParaView preset JSON (stages::parseTransferFunction, what --tf FILE.json reads).
// Accepted presets must give finite colors and opacities in [0, 1] everywhere, and a table.
#include <cmath>
#include <cstdint>
#include <string_view>

#include "stages/transfer_function.hpp"
#include "stages/transfer_table.hpp"
#include "tests/fuzz/fuzz_util.hpp"

namespace {

bool unit(double v) { return std::isfinite(v) && v >= 0.0 && v <= 1.0; }

/// Interpolated colors: HSV and Lab conversions (VTK's operation order) may round a channel
/// to 1 + 2^-52 (found by this target: HSV red -> blue at x = 0.75); that is not a defect.
bool nearUnit(double v) { return std::isfinite(v) && v >= -1e-9 && v <= 1.0 + 1e-9; }

} // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
{
    const std::string_view text(reinterpret_cast<const char*>(data), size);
    vx::fuzz::expectOnlyInputErrors([&] {
        const vx::stages::TransferFunction tf = vx::stages::parseTransferFunction(text, "fuzz.json");
        VX_FUZZ_EXPECT(!tf.colors.empty() && !tf.opacity.empty());
        for (std::size_t i = 0; i < tf.colors.size(); ++i) {
            const vx::stages::ColorPoint& p = tf.colors[i];
            VX_FUZZ_EXPECT(unit(p.x) && unit(p.r) && unit(p.g) && unit(p.b));
            VX_FUZZ_EXPECT(i == 0 || p.x >= tf.colors[i - 1].x);
        }
        for (std::size_t i = 0; i < tf.opacity.size(); ++i) {
            const vx::stages::OpacityPoint& p = tf.opacity[i];
            VX_FUZZ_EXPECT(unit(p.x) && unit(p.a) && unit(p.midpoint) && unit(p.sharpness));
            VX_FUZZ_EXPECT(i == 0 || p.x >= tf.opacity[i - 1].x);
        }
        // Between and at the points, and outside [0, 1] (clamped).
        for (double x : {-1.0, 0.0, 1e-9, 0.1, 0.25, 0.5, 0.5 + 1e-12, 0.75, 0.999999, 1.0, 2.0}) {
            const auto c = tf.color(x);
            VX_FUZZ_EXPECT(nearUnit(c[0]) && nearUnit(c[1]) && nearUnit(c[2]));
            VX_FUZZ_EXPECT(unit(tf.alpha(x)));
        }
        for (const vx::stages::ColorPoint& p : tf.colors) VX_FUZZ_EXPECT(nearUnit(tf.color(p.x)[0]));
        for (const vx::stages::OpacityPoint& p : tf.opacity) VX_FUZZ_EXPECT(unit(tf.alpha(p.x)));
        const vx::stages::TransferTable table(tf, 0.0, 1.0, 0.5, 64);
        for (double v : {0.0, 0.3, 1.0}) {
            const auto c = table.color(v);
            VX_FUZZ_EXPECT(std::isfinite(c[0]) && std::isfinite(c[1]) && std::isfinite(c[2]));
        }
    });
    return 0;
}
