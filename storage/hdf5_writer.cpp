// HDF5 back-end, writing (createVolume "file.h5:/name"): a chunked dataset written slab by slab
// into a new file, a pipeline::AtomicFile that replaces the target when committed; an existing
// file holding other objects is refused unless ExistingFile::Replace. Free space and the file
// size limit are checked before each slab (h5::WriteRoom), so a full disk fails here, not in
// HDF5's flush.
#include "storage/volume_hdf5.hpp"

#include <algorithm>
#include <filesystem>
#include <mutex>

#include "pipeline/atomic_file.hpp"
#include "pipeline/error.hpp"
#include "storage/dtype.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::detail {

namespace fs = std::filesystem;

namespace {

constexpr std::size_t kWriteCacheMaxBytes = 256u << 20;

class Hdf5VolumeWriter final : public VolumeWriter {
public:
    Hdf5VolumeWriter(const std::string& file, const std::string& dataset, const VolumeInfo& info, ExistingFile existing);
    ~Hdf5VolumeWriter() override;

    void writeSlab(std::int64_t z0, std::int64_t nz, std::span<const float> values) override;
    void setValueRange(std::pair<double, double> range) override;
    void commit() override;

private:
    VolumeInfo m_info;
    std::string m_name;
    fs::path m_target;
    // Declared before the HDF5 objects, so destroyed after them: the dataset closes, then the
    // file, then the temporary is removed.
    std::unique_ptr<pipeline::AtomicFile> m_temp;
    h5::OutputFile m_file;
    h5::Id m_dset;
    std::unique_ptr<h5::WriteRoom> m_room;
    std::uint64_t m_bytesWritten = 0; ///< given to H5Dwrite so far (HDF5 may hold some in its cache)
    std::mutex m_mutex;               ///< guards m_written, m_bytesWritten and m_committed
    detail::WrittenSlices m_written;
    bool m_committed = false;
};

/// Refuses to replace an existing file that holds more than `dataset` (and the groups above
/// it), unless told to: an HDF5 file is a container, and the user named one of its datasets.
void checkExistingFile(const std::string& file, const std::string& dataset, ExistingFile existing)
{
    std::error_code ec;
    if (existing == ExistingFile::Replace || !fs::exists(file, ec)) return;
    const std::string name = file + ":" + dataset;
    const std::string advice = "; name a new file, or pass --overwrite to replace the whole file";
    if (!fs::is_regular_file(file, ec) || !looksLikeHdf5(file)) {
        throw InputError(name + ": " + file + " exists and is not an HDF5 file" + advice);
    }
    std::vector<std::string> others;
    try {
        h5::Id f = h5::fileOpenReadOnly(file);
        for (const std::string& link : h5::listLinks(f.get(), 1000, file)) {
            const bool ancestor = dataset.size() > link.size() && dataset.compare(0, link.size(), link) == 0 &&
                                  dataset[link.size()] == '/';
            if (link != dataset && !ancestor) others.push_back(link);
        }
    } catch (const Error&) {
        throw InputError(name + ": " + file + " exists and cannot be read as HDF5" + advice);
    }
    if (!others.empty()) {
        throw InputError(name + ": " + file + " exists and holds other objects (" + printableText(others.front()) +
                         (others.size() > 1 ? ", ..." : "") + ")" + advice);
    }
}

Hdf5VolumeWriter::Hdf5VolumeWriter(const std::string& file, const std::string& dataset, const VolumeInfo& info,
                                   ExistingFile existing)
    : m_info(info), m_name(file + ":" + dataset), m_target(file)
{
    pipeline::checkOutputs({}, {file});
    checkExistingFile(file, dataset, existing);
    const Index3& d = m_info.dims;
    const std::vector<hsize_t> dims{static_cast<hsize_t>(d[2]), static_cast<hsize_t>(d[1]), static_cast<hsize_t>(d[0])};
    std::vector<hsize_t> chunk(3);
    for (std::size_t a = 0; a < 3; ++a) {
        chunk[a] = std::min<hsize_t>(64, dims[a]);
    }
    m_info.chunk = Index3{static_cast<std::int64_t>(chunk[2]), static_cast<std::int64_t>(chunk[1]),
                          static_cast<std::int64_t>(chunk[0])};
    m_info.filters.clear();
    const std::size_t chunkBytes = static_cast<std::size_t>(chunk[0] * chunk[1] * chunk[2]) * dtypeSize(m_info.dtype);
    const std::uint64_t chunks = std::uint64_t((dims[0] + chunk[0] - 1) / chunk[0]) * ((dims[1] + chunk[1] - 1) / chunk[1]) *
                                 ((dims[2] + chunk[2] - 1) / chunk[2]);

    // Room kept for what the close writes after the data: the chunk index (a few dozen bytes a
    // chunk), object headers and attributes. The file holds no more than that beyond its
    // (uncompressed) data, so a volume that cannot fit is refused before anything is written.
    m_room = std::make_unique<h5::WriteRoom>(m_target, (256u << 10) + 64 * chunks);
    {
        h5::Lock lock;
        m_room->check(H5I_INVALID_HID, chunks * chunkBytes, m_target, "");
    }
    m_temp = std::make_unique<pipeline::AtomicFile>(m_target);
    m_file.create(m_temp->temporary(), m_target, false);
    h5::Id space = h5::spaceCreateSimple(dims, m_name);
    h5::Id lcpl = h5::plistCreate(H5P_LINK_CREATE, m_name);
    h5::plistSetCreateIntermediateGroup(lcpl.get(), true, m_name);
    h5::Id dcpl = h5::plistCreate(H5P_DATASET_CREATE, m_name);
    h5::plistSetChunk(dcpl.get(), chunk, m_name);
    // Slabs rarely align with chunk layers: a cache holding one whole layer of chunks keeps
    // partly written chunks in memory until complete (w0 = 1 evicts complete ones first).
    const std::size_t layerChunks =
        static_cast<std::size_t>(((dims[1] + chunk[1] - 1) / chunk[1]) * ((dims[2] + chunk[2] - 1) / chunk[2]));
    const std::size_t cacheBytes = std::clamp<std::size_t>((layerChunks + 1) * chunkBytes, 1u << 20,
                                                           std::max(kWriteCacheMaxBytes, chunkBytes));
    h5::Id dapl = h5::plistCreate(H5P_DATASET_ACCESS, m_name);
    h5::plistSetChunkCache(dapl.get(), chunkCacheSlots(cacheBytes, chunkBytes), cacheBytes, 1.0, m_name);
    m_dset = h5::datasetCreate(m_file.get(), dataset, h5::fileType(m_info.dtype), space.get(), lcpl.get(), dcpl.get(),
                               dapl.get(), m_name);
    m_written.reset(d[2]);
}

Hdf5VolumeWriter::~Hdf5VolumeWriter()
{
    m_dset.closeNothrow();
    m_file.closeQuietly(); // a failed write's flush fails too; the one-line error is said already
}

void Hdf5VolumeWriter::writeSlab(std::int64_t z0, std::int64_t nz, std::span<const float> values)
{
    const Index3& d = m_info.dims;
    VX_CHECK(z0 >= 0 && nz >= 0 && z0 + nz <= d[2]);
    VX_CHECK(values.size() == static_cast<std::size_t>(nz * d[1] * d[0]));
    {
        std::lock_guard lock(m_mutex);
        VX_CHECK(!m_committed);
    }
    if (nz == 0) {
        return;
    }
    const std::vector<hsize_t> start{static_cast<hsize_t>(z0), 0, 0};
    const std::vector<hsize_t> count{static_cast<hsize_t>(nz), static_cast<hsize_t>(d[1]), static_cast<hsize_t>(d[0])};
    // Convert outside the storage lock: only the H5Dwrite itself is serialized.
    std::vector<std::byte> converted;
    const void* data = values.data();
    hid_t memType = H5T_NATIVE_FLOAT;
    if (m_info.dtype != DType::F32) {
        converted.resize(values.size() * dtypeSize(m_info.dtype));
        convertFromFloat(m_info.dtype, values, converted);
        data = converted.data();
        memType = memoryType(m_info.dtype);
    }
    const std::uint64_t slabBytes = values.size() * dtypeSize(m_info.dtype);
    {
        // Before HDF5 writes (or caches) the slab: what is not in the file yet must still fit.
        std::lock_guard lock(m_mutex);
        h5::Lock h5lock;
        hsize_t size = 0;
        if (H5Fget_filesize(m_file.get(), &size) < 0) H5Eclear2(H5E_DEFAULT); // (then counted as empty)
        const std::uint64_t pending = m_bytesWritten + slabBytes > size ? m_bytesWritten + slabBytes - size : 0;
        m_room->check(m_file.get(), pending, m_target, "");
        m_bytesWritten += slabBytes;
    }
    h5::Id fileSpace = h5::datasetSpace(m_dset.get(), m_name);
    h5::spaceSelectHyperslab(fileSpace.get(), start, count, m_name);
    h5::Id memSpace = h5::spaceCreateSimple(count, m_name);
    try {
        h5::datasetWrite(m_dset.get(), memType, memSpace.get(), fileSpace.get(), data, m_name);
    } catch (const Error& e) {
        h5::throwWriteError(m_target, "", e.what());
    }

    std::lock_guard lock(m_mutex);
    m_written.mark(z0, nz);
}

void Hdf5VolumeWriter::setValueRange(std::pair<double, double> range)
{
    VolumeInfo probe;
    probe.valueRange = range;
    checkGeometry(probe, m_name);
    std::lock_guard lock(m_mutex);
    m_info.valueRange = range;
}

void Hdf5VolumeWriter::commit()
{
    std::lock_guard lock(m_mutex);
    VX_CHECK(!m_committed);
    m_written.checkComplete(m_name);
    const Vec3d& s = m_info.spacing;
    const Vec3d& o = m_info.origin;
    try {
        h5::attributeWriteDoubles(m_dset.get(), "spacing", {s[0], s[1], s[2]}, m_name);
        h5::attributeWriteDoubles(m_dset.get(), "origin", {o[0], o[1], o[2]}, m_name);
        if (m_info.valueRange) {
            h5::attributeWriteDoubles(m_dset.get(), "value_range", {m_info.valueRange->first, m_info.valueRange->second},
                                      m_name);
        }
        m_dset.close(m_name);
    } catch (const Error& e) {
        h5::throwWriteError(m_target, "", e.what());
    }
    m_file.close(m_target); // flushes: write errors surface here, before the rename
    m_temp->commit();
    m_committed = true;
}

} // namespace

std::unique_ptr<VolumeWriter> createHdf5Volume(const std::string& file, const std::string& dataset,
                                               const VolumeInfo& info, ExistingFile existing)
{
    return std::make_unique<Hdf5VolumeWriter>(file, dataset, info, existing);
}


} // namespace vx::storage::detail
