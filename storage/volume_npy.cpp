// NumPy .npy back-end (format versions 1.0, 2.0 and 3.0): a 3-D C-order array of shape
// (z, y, x), as NumPy and h5py users write volumes.
//
// The file is never loaded: read() fetches the requested rows with pread (byte-swapped for
// '>' dtypes) through the dense-box reader the raw and NRRD back-ends use, so it is
// thread-safe without a lock and reads only what is asked for. A file that shrinks while it
// is read gives a one-line error (the read comes up short), never a signal.
#include <atomic>
#include <filesystem>
#include <span>
#include <string>

#include "pipeline/error.hpp"
#include "pipeline/trace.hpp"
#include "storage/dense_box.hpp"
#include "storage/dtype.hpp"
#include "storage/npy.hpp"
#include "storage/posix_file.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::detail {

namespace fs = std::filesystem;

namespace {

class NpyVolumeSource final : public VolumeSource {
public:
    NpyVolumeSource(const fs::path& path, const std::string& name);

    const VolumeInfo& info() const noexcept override { return m_info; }
    void read(const Index3& lo, const Index3& count, std::span<float> dst) const override;
    /// Stored bytes are the values: as many decoded as read.
    IoCounters ioCounters() const override { return {m_bytesRead.load(), m_bytesRead.load(), 0, 0}; }

private:
    VolumeInfo m_info;
    mutable std::atomic<std::uint64_t> m_bytesRead{0};
    std::string m_what; ///< the file, for messages
    posix::Fd m_fd;
    std::int64_t m_dataOffset = 0;
    bool m_swap = false;
};

NpyVolumeSource::NpyVolumeSource(const fs::path& path, const std::string& name) : m_what(path.string())
{
    m_info.name = name;
    m_info.format = "npy";
    posix::InputFile in = posix::openInput(path);
    const npy::Header h = npy::readHeader(in.fd.get(), static_cast<std::uint64_t>(in.size), m_what);
    m_info.dtype = npy::scalarType(h.descr, m_swap, m_what);
    if (h.fortranOrder) {
        throw InputError(m_what + ": Fortran-order arrays are not supported; use np.ascontiguousarray");
    }
    if (h.shape.size() != 3) {
        throw InputError(m_what + ": array is " + std::to_string(h.shape.size()) + "-D, shape " + npy::shapeText(h.shape) +
                         "; need a 3-D array (z, y, x)");
    }
    // C order (z, y, x): the last axis varies fastest, which is our x.
    m_info.dims = {h.shape[2], h.shape[1], h.shape[0]};
    const std::int64_t count = checkedVoxelCount(m_info.dims, m_info.dtype, m_what);
    checkedVoxelCount(m_info.dims, DType::F64, m_what); // float buffers sized from dims must fit too

    m_dataOffset = static_cast<std::int64_t>(h.dataOffset);
    const std::int64_t payload = count * static_cast<std::int64_t>(dtypeSize(m_info.dtype));
    if (in.size - m_dataOffset < payload) {
        throw InputError(m_what + ": truncated: " + std::to_string(in.size - m_dataOffset) + " bytes of data, expected " +
                         std::to_string(payload) + " for shape " + npy::shapeText(h.shape) + " " + h.descr);
    }
    m_fd = std::move(in.fd);
}

void NpyVolumeSource::read(const Index3& lo, const Index3& count, std::span<float> dst) const
{
    pipeline::trace::ScopedSpan span("read", -1, dst.size() * dtypeSize(m_info.dtype));
    if (!detail::checkReadBox(m_info, lo, count, dst)) {
        return;
    }
    readDenseBox(m_info.dims, m_info.dtype, m_swap, lo, count, dst, [&](std::int64_t offset, std::span<std::byte> bytes) {
        posix::preadAll(m_fd.get(), bytes.data(), bytes.size(), m_dataOffset + offset, m_what);
        m_bytesRead.fetch_add(bytes.size(), std::memory_order_relaxed);
    });
}

} // namespace

std::unique_ptr<VolumeSource> openNpyVolume(const std::string& path, const std::string& name)
{
    return std::make_unique<NpyVolumeSource>(fs::path(path), name);
}

} // namespace vx::storage::detail
