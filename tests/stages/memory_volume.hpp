// An in-memory VolumeSource for tests: a dense float array with the file conventions.
#pragma once

#include <algorithm>
#include <cstring>
#include <vector>

#include "storage/synthetic.hpp"
#include "storage/volume.hpp"

namespace vx::test {

class MemoryVolume final : public storage::VolumeSource {
public:
    MemoryVolume(storage::Index3 dims, std::vector<float> values, storage::Vec3d spacing = {1, 1, 1})
        : m_values(std::move(values))
    {
        m_info.dims = dims;
        m_info.dtype = storage::DType::F32;
        m_info.spacing = spacing;
        m_info.name = "memory";
    }
    static MemoryVolume constant(storage::Index3 dims, float v, storage::Vec3d spacing = {1, 1, 1})
    {
        return MemoryVolume(dims, std::vector<float>(std::size_t(dims[0] * dims[1] * dims[2]), v), spacing);
    }
    static MemoryVolume synthetic(storage::SyntheticKind kind, storage::Index3 dims)
    {
        std::vector<float> v(std::size_t(dims[0] * dims[1] * dims[2]));
        storage::generateSlab(kind, dims, 1, 0, dims[2], v);
        return MemoryVolume(dims, std::move(v));
    }
    const storage::VolumeInfo& info() const noexcept override { return m_info; }
    void read(const storage::Index3& lo, const storage::Index3& count, std::span<float> dst) const override
    {
        const auto& d = m_info.dims;
        std::size_t out = 0;
        for (std::int64_t z = lo[2]; z < lo[2] + count[2]; ++z)
            for (std::int64_t y = lo[1]; y < lo[1] + count[1]; ++y) {
                const float* row = m_values.data() + (z * d[1] + y) * d[0] + lo[0];
                std::memcpy(dst.data() + out, row, std::size_t(count[0]) * sizeof(float));
                out += std::size_t(count[0]);
            }
    }
    float& at(std::int64_t x, std::int64_t y, std::int64_t z)
    {
        return m_values[std::size_t((z * m_info.dims[1] + y) * m_info.dims[0] + x)];
    }

private:
    storage::VolumeInfo m_info;
    std::vector<float> m_values;
};

} // namespace vx::test
