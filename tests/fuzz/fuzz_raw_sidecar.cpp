// Fuzz target: raw-volume sidecar JSON (storage::detail::parseRawSidecar). Whatever it
// accepts must be safe to size buffers and place voxels from.
#include <cmath>
#include <cstdint>
#include <string_view>

#include "storage/dtype.hpp"
#include "storage/volume_detail.hpp"
#include "tests/fuzz/fuzz_util.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
{
    const std::string_view text(reinterpret_cast<const char*>(data), size);
    vx::fuzz::expectOnlyInputErrors([&] {
        const vx::storage::detail::RawSidecar s = vx::storage::detail::parseRawSidecar(text, "/fuzz/vol.json");
        VX_FUZZ_EXPECT(!s.rawFile.empty());
        if (s.dims) {
            std::int64_t count = 1;
            for (std::int64_t d : *s.dims) {
                VX_FUZZ_EXPECT(d >= 1 && d <= vx::storage::kMaxVolumeAxis);
                count *= d; // each <= 2^31 and the product checked: cannot overflow here
            }
            VX_FUZZ_EXPECT(count <= vx::storage::kMaxVolumeVoxels);
        }
        for (int a = 0; a < 3; ++a) {
            VX_FUZZ_EXPECT(std::isfinite(s.spacing[a]) && s.spacing[a] > 0);
            VX_FUZZ_EXPECT(std::isfinite(s.origin[a]));
        }
        if (s.valueRange) {
            VX_FUZZ_EXPECT(std::isfinite(s.valueRange->first) && std::isfinite(s.valueRange->second));
            VX_FUZZ_EXPECT(s.valueRange->first <= s.valueRange->second);
        }
    });
    return 0;
}
