#include <algorithm>
#include <vector>

#include <tbb/parallel_for.h>

#include "pipeline/error.hpp"
#include "pipeline/trace.hpp"
#include "storage/volume.hpp"

namespace vx::storage {
namespace {

class ResidentVolume final : public VolumeSource {
public:
    explicit ResidentVolume(const VolumeSource& source) : m_info(source.info())
    {
        const Index3& d = m_info.dims;
        m_values.resize(std::size_t(m_info.voxelCount()));
        // Slabs of about 16 MiB: several in flight so conversion overlaps serialized reads.
        const std::int64_t slice = d[0] * d[1];
        const std::int64_t slabZ = std::max<std::int64_t>(1, (std::int64_t(16) << 20) / std::int64_t(sizeof(float)) / slice);
        const std::int64_t slabs = (d[2] + slabZ - 1) / slabZ;
        pipeline::trace::ScopedSpan span("read", -1, m_values.size() * sizeof(float));
        tbb::parallel_for(std::int64_t(0), slabs, [&](std::int64_t s) {
            const std::int64_t z0 = s * slabZ, nz = std::min(slabZ, d[2] - z0);
            source.read({0, 0, z0}, {d[0], d[1], nz}, std::span<float>(m_values.data() + z0 * slice, std::size_t(nz * slice)));
        });
        m_info.name = source.info().name;
    }
    const VolumeInfo& info() const noexcept override { return m_info; }
    void read(const Index3& lo, const Index3& count, std::span<float> dst) const override
    {
        VX_CHECK(dst.size() == std::size_t(count[0] * count[1] * count[2]));
        const Index3& d = m_info.dims;
        std::size_t out = 0;
        for (std::int64_t z = lo[2]; z < lo[2] + count[2]; ++z)
            for (std::int64_t y = lo[1]; y < lo[1] + count[1]; ++y) {
                const float* row = m_values.data() + (z * d[1] + y) * d[0] + lo[0];
                std::copy(row, row + count[0], dst.data() + out);
                out += std::size_t(count[0]);
            }
    }
    const float* residentData() const noexcept override { return m_values.data(); }

private:
    VolumeInfo m_info;
    std::vector<float> m_values;
};

} // namespace

std::unique_ptr<VolumeSource> loadResident(const VolumeSource& source) { return std::make_unique<ResidentVolume>(source); }

} // namespace vx::storage
