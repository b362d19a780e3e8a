// Fuzz target: raw-volume sidecar JSON (storage::detail::parseRawSidecar). Whatever it
// accepts must be safe to size buffers and place voxels from, and the raw file it names is
// either inside the sidecar's folder or refused (storage::detail::referencedFile).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <string_view>

#include "storage/dtype.hpp"
#include "storage/volume_detail.hpp"
#include "tests/fuzz/fuzz_util.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
{
    const std::string_view text(reinterpret_cast<const char*>(data), size);
    vx::fuzz::expectOnlyInputErrors([&] {
        const vx::storage::detail::RawSidecar s = vx::storage::detail::parseRawSidecar(text, "/fuzz/vol.json");
        VX_FUZZ_EXPECT(!s.rawFile.empty() && !s.rawName.empty());
        // Only a file inside /fuzz may be read, whatever "file" says ("..", absolute paths).
        const std::filesystem::path raw = vx::storage::detail::referencedFile(s.path, s.rawName, false);
        std::error_code ec;
        const std::filesystem::path where = std::filesystem::weakly_canonical(raw, ec);
        VX_FUZZ_EXPECT(!ec);
        VX_FUZZ_EXPECT(std::distance(where.begin(), where.end()) >= 2 && *std::next(where.begin()) == "fuzz");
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
