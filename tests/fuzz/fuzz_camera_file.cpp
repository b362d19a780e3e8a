// Fuzz target: ParaView camera files (stages::parseCameraFile, what --camera FILE.pvcc reads),
// then the camera set up from what it accepted. Accepted files give finite vectors, a view
// angle in (0, 180) and a positive parallel scale; the camera built from them is either
// refused with a one-line InputError or finite, with orthonormal axes.
#include <cmath>
#include <cstdint>
#include <string_view>

#include "stages/camera.hpp"
#include "stages/camera_file.hpp"
#include "tests/fuzz/fuzz_util.hpp"

namespace {

bool finite(const vx::hd::Vec3d& v) { return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z); }

bool unitLength(const vx::hd::Vec3d& v) { return std::abs(vx::hd::length(v) - 1.0) < 1e-9; }

} // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
{
    const std::string_view text(reinterpret_cast<const char*>(data), size);
    vx::fuzz::expectOnlyInputErrors([&] {
        const vx::stages::SavedCamera saved = vx::stages::parseCameraFile(text, "fuzz.pvcc");
        VX_FUZZ_EXPECT(finite(saved.position) && finite(saved.focalPoint) && finite(saved.viewUp));
        VX_FUZZ_EXPECT(saved.viewAngle > 0 && saved.viewAngle < 180);
        VX_FUZZ_EXPECT(!saved.parallelScale || (*saved.parallelScale > 0 && std::isfinite(*saved.parallelScale)));
        for (const bool parallel : {false, true}) {
            vx::stages::CameraOptions o;
            o.width = 16, o.height = 12;
            o.saved = saved;
            o.parallel = parallel || saved.parallel;
            o.azimuth = 30, o.elevation = 20, o.roll = 10;
            vx::fuzz::expectOnlyInputErrors([&] {
                const vx::stages::Camera c(vx::stages::Bounds{{0, 0, 0}, {10, 20, 5}}, o);
                VX_FUZZ_EXPECT(finite(c.position()) && finite(c.focalPoint()));
                VX_FUZZ_EXPECT(unitLength(c.direction()) && unitLength(c.right()) && unitLength(c.viewUp()));
                VX_FUZZ_EXPECT(std::abs(vx::hd::dot(c.direction(), c.viewUp())) < 1e-6);
                VX_FUZZ_EXPECT(c.pixelSize() > 0 && std::isfinite(c.pixelSize()));
            });
        }
    });
    return 0;
}
