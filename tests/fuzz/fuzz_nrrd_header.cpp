// Fuzz target: NRRD headers (storage::detail::parseNrrdHeader) and, for attached headers
// that parse, the whole file through openVolume and a read of every voxel (up to 64 Ki) or of
// its corners: raw and gzip payloads, byte and line skips, truncation. A detached header's data
// file is either inside the header's folder or refused (storage::detail::referencedFile).
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "storage/dtype.hpp"
#include "storage/volume.hpp"
#include "storage/volume_detail.hpp"
#include "tests/fuzz/fuzz_util.hpp"

namespace {

namespace fs = std::filesystem;

/// One scratch file per process (libFuzzer may run several jobs in one folder).
const fs::path& scratchFile()
{
    static const fs::path p = fs::temp_directory_path() / ("vx_fuzz_nrrd_" + std::to_string(::getpid()) + ".nrrd");
    return p;
}

void readAll(const vx::storage::VolumeSource& v)
{
    const vx::storage::Index3& d = v.info().dims;
    if (v.info().voxelCount() <= (1 << 16)) {
        std::vector<float> all(static_cast<std::size_t>(v.info().voxelCount()));
        v.read({0, 0, 0}, d, all);
        return;
    }
    float one = 0;
    v.read({0, 0, 0}, {1, 1, 1}, {&one, 1});
    v.read({d[0] - 1, d[1] - 1, d[2] - 1}, {1, 1, 1}, {&one, 1});
}

} // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
{
    const std::string bytes(reinterpret_cast<const char*>(data), size);
    bool attached = false;
    vx::fuzz::expectOnlyInputErrors([&] {
        std::istringstream in(bytes);
        const vx::storage::detail::NrrdHeader h = vx::storage::detail::parseNrrdHeader(in, scratchFile(), false);
        VX_FUZZ_EXPECT(h.dtype && h.sizes && h.encoding && h.endian);
        for (std::int64_t s : *h.sizes) VX_FUZZ_EXPECT(s >= 1 && s <= vx::storage::kMaxVolumeAxis);
        VX_FUZZ_EXPECT(h.dataFile || (h.headerEnd >= 0 && h.headerEnd <= static_cast<std::int64_t>(size)));
        attached = !h.dataFile;
        if (h.dataName) {
            const fs::path dataPath = vx::storage::detail::referencedFile(scratchFile(), *h.dataName, false);
            std::error_code ec;
            const fs::path folder = fs::weakly_canonical(scratchFile().parent_path(), ec);
            const fs::path where = fs::weakly_canonical(dataPath, ec);
            VX_FUZZ_EXPECT(!ec);
            VX_FUZZ_EXPECT(std::mismatch(folder.begin(), folder.end(), where.begin(), where.end()).first == folder.end());
        }
    });
    if (!attached) {
        return 0; // detached: the data file is named by the input; do not open arbitrary files
    }
    {
        std::ofstream out(scratchFile(), std::ios::binary | std::ios::trunc);
        out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    }
    vx::fuzz::expectOnlyInputErrors([&] {
        const auto volume = vx::storage::openVolume(scratchFile().string());
        VX_FUZZ_EXPECT(volume->info().voxelCount() >= 1);
        readAll(*volume);
    });
    return 0;
}
