// Fuzz target: NumPy .npy headers (storage::npy::parseHeader, the one parser behind volumes and
// images) and, for 3-D arrays that parse, the whole file through openVolume and a read of every
// voxel (up to 64 Ki) or of its corners: dtypes, byte order, data that ends early.
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <span>
#include <string>
#include <vector>

#include "storage/npy.hpp"
#include "storage/volume.hpp"
#include "tests/fuzz/fuzz_util.hpp"

namespace {

namespace fs = std::filesystem;

/// One scratch file per process (libFuzzer may run several jobs in one folder).
const fs::path& scratchFile()
{
    static const fs::path p = fs::temp_directory_path() / ("vx_fuzz_npy_" + std::to_string(::getpid()) + ".npy");
    return p;
}

} // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
{
    const auto bytes = std::as_bytes(std::span<const std::uint8_t>(data, size));
    bool volume = false;
    vx::fuzz::expectOnlyInputErrors([&] {
        const vx::storage::npy::Header h = vx::storage::npy::parseHeader(bytes, size, "fuzz.npy");
        VX_FUZZ_EXPECT(h.dataOffset >= 10 && h.dataOffset <= size);
        VX_FUZZ_EXPECT(h.dataOffset - (bytes[6] == std::byte{1} ? 10 : 12) <= vx::storage::npy::kMaxHeaderBytes);
        // What the writer writes for this descr and shape parses back to them.
        if (h.shape.size() <= 8 && h.descr.size() <= 16 && h.descr.find_first_of("'\\") == std::string::npos) {
            const std::string again = vx::storage::npy::headerBytes(h.descr, h.shape);
            const auto b = std::as_bytes(std::span<const char>(again.data(), again.size()));
            if (again.size() <= 65535 + 10) {
                const vx::storage::npy::Header back = vx::storage::npy::parseHeader(b, again.size(), "again.npy");
                VX_FUZZ_EXPECT(back.descr == h.descr && back.shape == h.shape && !back.fortranOrder);
                VX_FUZZ_EXPECT(back.dataOffset == again.size() && again.size() % 64 == 0);
            }
        }
        volume = h.shape.size() == 3;
    });
    if (!volume) {
        return 0;
    }
    {
        std::ofstream out(scratchFile(), std::ios::binary | std::ios::trunc);
        out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
    }
    vx::fuzz::expectOnlyInputErrors([&] {
        const auto v = vx::storage::openVolume(scratchFile().string());
        const vx::storage::Index3& d = v->info().dims;
        VX_FUZZ_EXPECT(v->info().voxelCount() >= 1);
        if (v->info().voxelCount() <= (1 << 16)) {
            std::vector<float> all(static_cast<std::size_t>(v->info().voxelCount()));
            v->read({0, 0, 0}, d, all);
            return;
        }
        float one = 0;
        v->read({0, 0, 0}, {1, 1, 1}, {&one, 1});
        v->read({d[0] - 1, d[1] - 1, d[2] - 1}, {1, 1, 1}, {&one, 1});
    });
    return 0;
}
