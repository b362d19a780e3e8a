// HDF5 back-end: a 3-D numeric dataset read through hyperslabs (HDF5 converts to float32) or,
// for filters voxstream decodes, chunk by chunk (its own chunk index, the chunk cache), and a
// chunked dataset written slab by slab into a new file under a temporary name.
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <atomic>
#include <memory>
#include <mutex>
#include <optional>

#include <tbb/parallel_for.h>

#include "pipeline/atomic_file.hpp"
#include "pipeline/error.hpp"
#include "pipeline/trace.hpp"
#include "storage/chunk_cache.hpp"
#include "storage/chunk_index.hpp"
#include "storage/codec.hpp"
#include "storage/dtype.hpp"
#include "storage/hdf5_util.hpp"
#include "storage/posix_file.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::detail {

namespace fs = std::filesystem;

namespace {

constexpr H5Z_filter_t kZstdFilterId = 32015; // registered id of the zstd HDF5 filter plugin
constexpr std::size_t kReadCacheBytes = 64u << 20;
constexpr std::size_t kWriteCacheMaxBytes = 256u << 20;
constexpr std::uint64_t kMaxChunkBytes = 256u << 20; ///< largest chunk read (see readLayout)

/// Stored bytes beyond what a chunk decodes to, plus compressors' worst-case growth (zstd and
/// deflate add well under 1%, and HDF5 stores a chunk its filters expanded unfiltered), mean
/// a corrupt chunk index.
std::size_t maxStoredBytes(std::size_t chunkBytes) { return chunkBytes + chunkBytes / 8 + (64u << 10); }

std::size_t nextPrime(std::size_t n)
{
    const auto isPrime = [](std::size_t v) {
        if (v < 2) {
            return false;
        }
        for (std::size_t d = 2; d * d <= v; ++d) {
            if (v % d == 0) {
                return false;
            }
        }
        return true;
    };
    while (!isPrime(n)) {
        ++n;
    }
    return n;
}

/// HDF5's advice: a prime about 100 times the number of chunks the cache holds. Never below
/// 12421, so small chunks in a 64 MiB cache still hash well; capped to keep the table small.
std::size_t chunkCacheSlots(std::size_t cacheBytes, std::size_t chunkBytes)
{
    const std::size_t chunks = cacheBytes / std::max<std::size_t>(chunkBytes, 1);
    return nextPrime(std::clamp<std::size_t>(chunks * 100, 12421, 1000003));
}

std::string typeClassName(H5T_class_t cls)
{
    switch (cls) {
    case H5T_INTEGER:
        return "integer";
    case H5T_FLOAT:
        return "float";
    case H5T_TIME:
        return "time";
    case H5T_STRING:
        return "string";
    case H5T_BITFIELD:
        return "bitfield";
    case H5T_OPAQUE:
        return "opaque";
    case H5T_COMPOUND:
        return "compound";
    case H5T_REFERENCE:
        return "reference";
    case H5T_ENUM:
        return "enum";
    case H5T_VLEN:
        return "variable-length";
    case H5T_ARRAY:
        return "array";
    default:
        return "unknown";
    }
}

hid_t memoryType(DType t)
{
    switch (t) {
    case DType::U8:
        return H5T_NATIVE_UINT8;
    case DType::I8:
        return H5T_NATIVE_INT8;
    case DType::U16:
        return H5T_NATIVE_UINT16;
    case DType::I16:
        return H5T_NATIVE_INT16;
    case DType::U32:
        return H5T_NATIVE_UINT32;
    case DType::I32:
        return H5T_NATIVE_INT32;
    case DType::F32:
        return H5T_NATIVE_FLOAT;
    case DType::F64:
        return H5T_NATIVE_DOUBLE;
    }
    return H5T_NATIVE_FLOAT;
}

/// "i64", "f16": how a type we do not support is named in messages. (snprintf rather than
/// "i" + std::to_string(): GCC 12 at -O3 warns falsely, -Wrestrict, on the latter here.)
std::string typeName(char kind, std::size_t bytes)
{
    char buf[24];
    std::snprintf(buf, sizeof buf, "%c%zu", kind, 8 * bytes);
    return buf;
}

std::string filterText(const h5::FilterInfo& f)
{
    const auto withLevel = [&](const char* name) {
        return f.cdValues.empty() ? std::string(name) : std::string(name) + "(" + std::to_string(f.cdValues[0]) + ")";
    };
    switch (f.id) {
    case H5Z_FILTER_DEFLATE:
        return withLevel("deflate");
    case H5Z_FILTER_SHUFFLE:
        return "shuffle";
    case H5Z_FILTER_FLETCHER32:
        return "fletcher32";
    case H5Z_FILTER_SZIP:
        return "szip";
    case H5Z_FILTER_NBIT:
        return "nbit";
    case H5Z_FILTER_SCALEOFFSET:
        return "scaleoffset";
    case kZstdFilterId:
        return withLevel("zstd");
    default:
        break;
    }
    std::string text = "filter";
    text += std::to_string(f.id);
    if (!f.name.empty()) {
        text += "(" + f.name + ")";
    }
    return text;
}

/// Reads a numeric attribute of exactly n values as doubles; nullopt when absent.
std::optional<std::vector<double>> readDoubles(hid_t obj, const std::string& attr, std::size_t n,
                                               const std::string& name)
{
    if (!h5::attributeExists(obj, attr, name)) {
        return std::nullopt;
    }
    const std::string context = name + ": attribute " + attr;
    h5::Id a = h5::attributeOpen(obj, attr, context);
    h5::Id type = h5::attributeType(a.get(), context);
    const H5T_class_t cls = h5::typeClass(type.get(), context);
    if (cls != H5T_INTEGER && cls != H5T_FLOAT) {
        throw InputError(context + " is not numeric (" + typeClassName(cls) + ")");
    }
    h5::Id space = h5::attributeSpace(a.get(), context);
    std::size_t count = 1;
    for (hsize_t d : h5::spaceDims(space.get(), context)) {
        count *= static_cast<std::size_t>(d);
    }
    if (h5::spaceClass(space.get(), context) == H5S_NULL) {
        count = 0;
    }
    if (count != n) {
        throw InputError(context + " holds " + std::to_string(count) + " values, need " + std::to_string(n));
    }
    std::vector<double> values(n);
    h5::attributeRead(a.get(), H5T_NATIVE_DOUBLE, values.data(), context);
    return values;
}

// ---------------------------------------------------------------------------------------------

class Hdf5VolumeSource final : public VolumeSource {
public:
    Hdf5VolumeSource(const std::string& file, const std::string& dataset, const std::string& name,
                     const OpenOptions& options);

    const VolumeInfo& info() const noexcept override { return m_info; }
    void read(const Index3& lo, const Index3& count, std::span<float> dst) const override;
    void readStrided(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                     BlockSink* sink) const override;
    IoCounters ioCounters() const override;
    void setCacheCapacity(std::size_t bytes) override { m_cacheBytes = bytes; }
    std::size_t cacheCapacity() const noexcept override { return m_fastPath ? m_cacheBytes : 0; }
    bool setChunkCheck(ChunkCheck check) override
    {
        if (!m_fastPath) return false;
        m_chunkCheck = std::move(check);
        return true;
    }
    void prefetch(const Index3& lo, const Index3& count) const override;

private:
    /// The chunks a read of the box touches, z slowest; whole: the box is exactly one chunk
    /// (read without the cache).
    std::vector<Index3> chunksOf(const Index3& lo, const Index3& count, bool& whole) const;
    /// The fast path: raw chunks under the storage mutex, decoded in parallel outside it,
    /// through the chunk cache.
    void readChunked(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                     BlockSink* sink) const;
    /// wait = false: nullptr when another reader is decoding the chunk right now.
    ChunkCache::Ptr decodedChunk(const Index3& chunkIndex, bool wait = true) const;
    /// Reads chunk ci's stored bytes and decodes them into `decoded` (resized to a chunk).
    void loadChunk(const Index3& ci, std::uint64_t key, ChunkCache::Bytes& decoded) const;
    std::uint64_t chunkKey(const Index3& ci) const noexcept;

    void openFile(const std::string& file);
    void checkPath(const std::string& dataset);
    void readShapeAndType();
    void readLayout();
    void readAttributes();
    /// Files the dataset's storage lies in besides this one (external storage, a virtual
    /// dataset's sources): checked before HDF5 opens any (OpenOptions::allowExternalFiles).
    void checkOtherFiles(const std::string& file);
    /// Builds m_chunkTable from the file's own chunk index when it is one voxstream reads
    /// (h5::readChunkTable); otherwise leaves it empty: chunks then go through H5Dread_chunk.
    void readChunkIndex();

    VolumeInfo m_info;
    OpenOptions m_options;
    std::string m_dataset;
    std::string m_missingFilter; ///< a filter HDF5 cannot apply here; reads will fail
    h5::Id m_file;
    h5::Id m_dset;
    std::vector<FilterStep> m_pipeline;
    bool m_fastPath = false;
    /// Set: chunk linear index -> place in the file, read from m_map (else with pread on m_fd), no HDF5 call.
    std::vector<h5::ChunkLocation> m_chunkTable;
    posix::Fd m_fd; ///< from openFile; kept when the chunk table reads through it
    bool m_keepFd = false;
    posix::MappedFile m_map;
    bool m_nativeOrder = true; ///< stored little-endian (or one byte): chunk bytes convert as they are
    std::size_t m_cacheBytes = std::size_t(256) << 20;
    ChunkCheck m_chunkCheck; ///< set before the first read, then only called
    mutable std::once_flag m_cacheOnce;
    mutable std::unique_ptr<ChunkCache> m_cache;
    mutable std::atomic<std::uint64_t> m_bytesRead{0}, m_bytesDecoded{0};
};

Hdf5VolumeSource::Hdf5VolumeSource(const std::string& file, const std::string& dataset, const std::string& name,
                                   const OpenOptions& options)
    : m_options(options), m_dataset(dataset)
{
    m_info.name = name;
    openFile(file);
    checkPath(dataset);
    m_dset = h5::datasetOpen(m_file.get(), dataset, H5P_DEFAULT, name);
    checkOtherFiles(file);
    readShapeAndType();
    readLayout();
    readAttributes();

    // Reopen with a chunk cache that holds whole chunks across neighbouring brick reads
    // (65^3 bricks over 64^3 chunks touch each chunk from up to 8 bricks).
    if (m_info.chunk) {
        const std::size_t chunkBytes =
            static_cast<std::size_t>((*m_info.chunk)[0] * (*m_info.chunk)[1] * (*m_info.chunk)[2]) *
            dtypeSize(m_info.dtype);
        const std::size_t cacheBytes = std::max(kReadCacheBytes, std::min<std::size_t>(4 * chunkBytes, 1u << 30));
        h5::Id dapl = h5::plistCreate(H5P_DATASET_ACCESS, name);
        h5::plistSetChunkCache(dapl.get(), chunkCacheSlots(cacheBytes, chunkBytes), cacheBytes, 0.75, name);
        m_dset = h5::datasetOpen(m_file.get(), dataset, dapl.get(), name);
    }
    if (m_fastPath) {
        readChunkIndex();
    }
    if (!m_keepFd) m_fd.closeNothrow();
}

void Hdf5VolumeSource::checkOtherFiles(const std::string& file)
{
    const std::string& name = m_info.name;
    h5::Id dcpl = h5::datasetCreatePlist(m_dset.get(), name);
    const std::vector<std::string> externalFiles = h5::plistExternalFiles(dcpl.get(), name);
    const std::vector<std::string> virtualFiles = h5::plistVirtualFiles(dcpl.get(), name);
    // A virtual dataset's sources are looked up along a search path (HDF5_VDS_PREFIX, the
    // file's folder, the working directory), so where one would be read from is not known here.
    if (!virtualFiles.empty() && !m_options.allowExternalFiles) {
        throw InputError(name + ": a virtual dataset, which reads other files (" + printableText(virtualFiles.front()) +
                         (virtualFiles.size() > 1 ? ", ..." : "") + "); pass --allow-external-files to read it");
    }
    // External storage: HDF5_EXTFILE_PREFIX, when set, overrides the prefix set at open.
    std::string prefix = "${ORIGIN}";
    if (const char* env = std::getenv("HDF5_EXTFILE_PREFIX"); env && *env) prefix = env;
    const fs::path folder = fs::path(file).has_parent_path() ? fs::path(file).parent_path() : fs::path(".");
    if (prefix.rfind("${ORIGIN}", 0) == 0) prefix = folder.string() + prefix.substr(9);
    for (const std::string& external : externalFiles) {
        const fs::path named(external);
        const fs::path where = named.is_absolute() ? named : fs::absolute(fs::path(prefix) / named);
        const fs::path path = referencedFile(file, where, m_options.allowExternalFiles);
        posix::openInput(path, " (external storage of " + name + ")"); // a FIFO would block HDF5's read forever
        m_info.files.push_back(path.string());
    }
    if (!externalFiles.empty() && std::getenv("HDF5_EXTFILE_PREFIX") == nullptr) {
        // Relative names resolve against this file's folder, as checked above (HDF5's default
        // is the working directory). Only here: HDF5 refuses a second open of a dataset under
        // another prefix, so datasets without external storage keep the default.
        dcpl = h5::Id();
        m_dset.close(name);
        h5::Id dapl = h5::plistCreate(H5P_DATASET_ACCESS, name);
        h5::plistSetEfilePrefix(dapl.get(), "${ORIGIN}", name);
        m_dset = h5::datasetOpen(m_file.get(), m_dataset, dapl.get(), name);
    }
}

void Hdf5VolumeSource::readChunkIndex()
{
    if (m_options.chunkReads == ChunkReads::Locked || m_fd.get() < 0) {
        return;
    }
    const Index3& C = *m_info.chunk;
    const Index3& d = m_info.dims;
    h5::ChunkIndexExpect expect;
    expect.dims = {hsize_t(d[2]), hsize_t(d[1]), hsize_t(d[0])};
    expect.chunk = {hsize_t(C[2]), hsize_t(C[1]), hsize_t(C[0])};
    expect.elementSize = dtypeSize(m_info.dtype);
    expect.filtered = !m_pipeline.empty();
    expect.maxStoredBytes = maxStoredBytes(std::size_t(C[0] * C[1] * C[2]) * expect.elementSize);
    // Quietly: whatever readChunkTable does not take, H5Dread_chunk reads correctly (and
    // reports a corrupt index as it always did).
    std::optional<h5::ChunkTable> table = h5::readChunkTable(m_dset.get(), m_fd.get(), expect);
    if (!table) {
        return;
    }
    m_chunkTable = std::move(table->chunks);
    m_keepFd = true;
    m_info.readPath = "chunks decoded by voxstream, read without the HDF5 lock";
    if (m_options.chunkReads == ChunkReads::Pread) return;
    posix::MappedFile map(m_fd.get());
    // (the table holds no address past the end of the file; checked again against the mapping)
    const bool covered = std::all_of(m_chunkTable.begin(), m_chunkTable.end(), [&](const h5::ChunkLocation& at) {
        return at.size == 0 || (at.address <= map.size() && at.size <= map.size() - at.address);
    });
    if (map && covered) {
        m_map = std::move(map);
        m_info.readPath = "chunks decoded by voxstream, read from the mapped file without the HDF5 lock";
    }
}

void Hdf5VolumeSource::openFile(const std::string& file)
{
    // Opened here first, as every input is (a FIFO would block HDF5's open forever); the
    // descriptor then serves the chunk table's reads.
    m_fd = posix::openInput(file).fd;
    bool isHdf5 = false;
    try {
        isHdf5 = h5::fileIsHdf5(file);
    } catch (const Error& e) {
        throw InputError(file + ": not an HDF5 file (" + e.what() + ")");
    }
    if (!isHdf5) {
        throw InputError(file + ": not an HDF5 file");
    }
    try {
        m_file = h5::fileOpenReadOnly(file);
    } catch (const Error& e) {
        throw InputError(std::string(e.what()));
    }
}

void Hdf5VolumeSource::checkPath(const std::string& dataset)
{
    const std::string& name = m_info.name;
    // H5Lexists needs every parent to exist, so walk the path one component at a time.
    std::size_t pos = 0;
    while (pos < dataset.size()) {
        const std::size_t next = dataset.find('/', pos + 1);
        const std::string prefix = dataset.substr(0, next);
        if (prefix.size() > 1 && prefix.back() != '/' && !h5::linkExists(m_file.get(), prefix, name)) {
            throw InputError(name + ": no such dataset");
        }
        if (next == std::string::npos) {
            break;
        }
        pos = next;
    }
    h5::Id obj = h5::objectOpen(m_file.get(), dataset, name);
    switch (h5::identifierType(obj.get())) {
    case H5I_DATASET:
        return;
    case H5I_GROUP:
        throw InputError(name + ": not a dataset (a group)");
    case H5I_DATATYPE:
        throw InputError(name + ": not a dataset (a named datatype)");
    default:
        throw InputError(name + ": not a dataset");
    }
}

void Hdf5VolumeSource::readShapeAndType()
{
    const std::string& name = m_info.name;
    // Type first: a string or compound dataset is wrong whatever its shape.
    h5::Id type = h5::datasetType(m_dset.get(), name);
    const H5T_class_t tcls = h5::typeClass(type.get(), name);
    const std::size_t size = h5::typeSize(type.get(), name);
    std::optional<DType> dtype;
    std::string spelled;
    if (tcls == H5T_INTEGER) {
        const bool isSigned = h5::typeSign(type.get(), name) == H5T_SGN_2;
        spelled = typeName(isSigned ? 'i' : 'u', size);
        switch (size) {
        case 1:
            dtype = isSigned ? DType::I8 : DType::U8;
            break;
        case 2:
            dtype = isSigned ? DType::I16 : DType::U16;
            break;
        case 4:
            dtype = isSigned ? DType::I32 : DType::U32;
            break;
        default:
            break;
        }
    } else if (tcls == H5T_FLOAT) {
        spelled = typeName('f', size);
        if (size == 4) {
            dtype = DType::F32;
        } else if (size == 8) {
            dtype = DType::F64;
        }
    } else {
        throw InputError(name + ": dataset type is not numeric (" + typeClassName(tcls) + ")");
    }
    if (!dtype) {
        throw InputError(name + ": dataset type " + spelled +
                         " is not supported (use u8, i8, u16, i16, u32, i32, f32 or f64)");
    }
    m_info.dtype = *dtype;
    const H5T_order_t order = h5::typeOrder(type.get(), name);
    m_nativeOrder = order == H5T_ORDER_LE || order == H5T_ORDER_NONE;

    h5::Id space = h5::datasetSpace(m_dset.get(), name);
    const H5S_class_t cls = h5::spaceClass(space.get(), name);
    if (cls == H5S_NULL) {
        throw InputError(name + ": dataset has no dataspace (null), need 3-D");
    }
    const std::vector<hsize_t> dims = h5::spaceDims(space.get(), name);
    if (dims.size() != 3) {
        throw InputError(name + ": dataset is " + std::to_string(dims.size()) + "-D, need 3-D");
    }
    m_info.dims = {static_cast<std::int64_t>(dims[2]), static_cast<std::int64_t>(dims[1]),
                   static_cast<std::int64_t>(dims[0])};
    for (hsize_t d : dims) {
        if (d == 0) {
            throw InputError(name + ": dataset is empty (" + dimsText(m_info.dims) + ")");
        }
        if (d > hsize_t(kMaxVolumeAxis)) { // also keeps the int64 dims above non-negative
            throw InputError(name + ": dataset dims " + std::to_string(dims[2]) + "x" + std::to_string(dims[1]) + "x" +
                             std::to_string(dims[0]) + " are too large");
        }
    }

    // Callers size float buffers from dims: keep their byte arithmetic (with room to spare,
    // hence 8 bytes a voxel) inside int64.
    checkedVoxelCount(m_info.dims, DType::F64, name);
}

void Hdf5VolumeSource::readLayout()
{
    const std::string& name = m_info.name;
    h5::Id dcpl = h5::datasetCreatePlist(m_dset.get(), name);
    if (h5::plistLayout(dcpl.get(), name) == H5D_CHUNKED) {
        const std::vector<hsize_t> chunk = h5::plistChunk(dcpl.get(), 3, name);
        if (chunk.size() == 3) {
            // Chunk buffers are sized from these: HDF5 itself bounds a chunk to 2^32 - 1 bytes
            // and each axis to 32 bits, but a crafted file is not held to what HDF5 writes.
            std::uint64_t bytes = dtypeSize(m_info.dtype);
            for (hsize_t c : chunk) {
                if (c == 0 || c > (hsize_t(1) << 32)) {
                    throw InputError(name + ": chunk shape " + std::to_string(chunk[2]) + "x" + std::to_string(chunk[1]) +
                                     "x" + std::to_string(chunk[0]) + " is not valid");
                }
                bytes *= c; // both factors <= 2^32 here: the product fits in 64 bits
                // A chunk is the unit of reading, decoding and caching: one above 256 MiB would
                // be allocated (and zero-filled, when never written) for every brick that
                // touches it, beyond any --memory budget. HDF5 itself allows up to 4 GiB.
                if (bytes > kMaxChunkBytes) {
                    throw InputError(name + ": chunk shape " + std::to_string(chunk[2]) + "x" + std::to_string(chunk[1]) +
                                     "x" + std::to_string(chunk[0]) +
                                     " holds more than 256 MiB (rechunk it, e.g. h5repack -l CHUNK=64x64x64)");
                }
            }
            m_info.chunk = Index3{static_cast<std::int64_t>(chunk[2]), static_cast<std::int64_t>(chunk[1]),
                                  static_cast<std::int64_t>(chunk[0])};
        }
    }
    for (const h5::FilterInfo& f : h5::plistFilters(dcpl.get(), name)) {
        m_info.filters.push_back(filterText(f));
        m_pipeline.push_back(FilterStep{unsigned(f.id), f.cdValues});
        if (m_missingFilter.empty() && !h5::filterAvailable(f.id)) {
            m_missingFilter = m_info.filters.back();
        }
    }
    // Big-endian chunks would need swapping after decoding: HDF5 converts those itself.
    m_fastPath = m_info.chunk.has_value() && canDecode(m_pipeline) && m_nativeOrder;
    if (m_fastPath) {
        m_info.readPath = "chunks decoded by voxstream";
    } else if (m_info.chunk) {
        m_info.readPath = "HDF5 hyperslabs (a filter voxstream does not decode: slower)";
    } else {
        m_info.readPath = "HDF5 hyperslabs (contiguous)";
    }
}

void Hdf5VolumeSource::readAttributes()
{
    const std::string& name = m_info.name;
    if (auto v = readDoubles(m_dset.get(), "spacing", 3, name)) {
        m_info.spacing = {(*v)[0], (*v)[1], (*v)[2]};
    }
    if (auto v = readDoubles(m_dset.get(), "origin", 3, name)) {
        m_info.origin = {(*v)[0], (*v)[1], (*v)[2]};
    }
    if (auto v = readDoubles(m_dset.get(), "value_range", 2, name)) {
        m_info.valueRange = std::pair{(*v)[0], (*v)[1]};
    }
    checkGeometry(m_info, name);
}

void Hdf5VolumeSource::read(const Index3& lo, const Index3& count, std::span<float> dst) const
{
    if (!detail::checkReadBox(m_info, lo, count, dst)) {
        return;
    }
    if (m_fastPath) {
        readChunked(lo, count, dst.data(), count[0], count[0] * count[1], nullptr);
        return;
    }
    const std::string& name = m_info.name;
    m_bytesRead.fetch_add(dst.size() * dtypeSize(m_info.dtype), std::memory_order_relaxed);
    const std::vector<hsize_t> start{static_cast<hsize_t>(lo[2]), static_cast<hsize_t>(lo[1]),
                                     static_cast<hsize_t>(lo[0])};
    const std::vector<hsize_t> extent{static_cast<hsize_t>(count[2]), static_cast<hsize_t>(count[1]),
                                      static_cast<hsize_t>(count[0])};
    try {
        pipeline::trace::ScopedSpan span("read", -1, dst.size() * dtypeSize(m_info.dtype));
        // A fresh file dataspace per call: selections are state, and read() runs on many threads.
        h5::Id fileSpace = h5::datasetSpace(m_dset.get(), name);
        h5::spaceSelectHyperslab(fileSpace.get(), start, extent, name);
        h5::Id memSpace = h5::spaceCreateSimple(extent, name);
        h5::datasetRead(m_dset.get(), H5T_NATIVE_FLOAT, memSpace.get(), fileSpace.get(), dst.data(), name);
    } catch (const Error& e) {
        if (!m_missingFilter.empty()) {
            throw InputError(name + ": cannot decode: HDF5 has no " + m_missingFilter +
                             " filter (set HDF5_PLUGIN_PATH to the plugin folder)");
        }
        // As in loadChunk: unless HDF5 reports an I/O error (with its errno), the file is corrupt.
        if (std::string_view(e.what()).find("errno") == std::string_view::npos) {
            throw InputError(std::string(e.what()) + " (corrupt file?)");
        }
        throw;
    }
}

// ---------------------------------------------------------------------------------------------

VolumeSource::IoCounters Hdf5VolumeSource::ioCounters() const
{
    IoCounters c;
    c.bytesRead = m_bytesRead.load();
    c.bytesDecoded = m_bytesDecoded.load();
    if (m_cache) {
        const ChunkCache::Counters k = m_cache->counters();
        c.cacheHits = k.hits;
        c.cacheMisses = k.misses;
    }
    return c;
}

void Hdf5VolumeSource::loadChunk(const Index3& ci, std::uint64_t key, ChunkCache::Bytes& decoded) const
{
    const Index3& C = *m_info.chunk;
    const std::size_t elem = dtypeSize(m_info.dtype);
    const std::size_t bytes = std::size_t(C[0] * C[1] * C[2]) * elem;
    thread_local std::vector<std::byte> raw; // reused: see h5::datasetReadChunk
    std::span<const std::byte> storedBytes;  // raw, or the chunk's bytes in the mapped file
    std::uint32_t mask = 0;
    bool stored = false;
    bool mapped = false; // storedBytes lie in m_map: the file may shrink under them (MappedFile)
    static constexpr const char* kShrank = "the file no longer holds it (truncated while open?)";
    const auto where = [&] {
        return m_info.name + ": chunk at (" + std::to_string(ci[0] * C[0]) + ", " + std::to_string(ci[1] * C[1]) + ", " +
               std::to_string(ci[2] * C[2]) + ")";
    };
    if (!m_chunkTable.empty()) {
        // The chunk's place came from the file's index at open: its bytes in the mapped file
        // (or a plain pread), no HDF5 call, no lock, so reads of different chunks run in parallel.
        pipeline::trace::ScopedSpan span("read", std::int64_t(key), 0);
        const h5::ChunkLocation& at = m_chunkTable[std::size_t(key)];
        stored = at.size != 0;
        if (stored && m_map) {
            storedBytes = m_map.bytes(at.address, at.size);
            mapped = true;
            // Its pages mapped here, so that the decode span times decoding alone.
            if (!m_map.populate(storedBytes)) throw InputError(where() + ": " + kShrank);
        } else if (stored) {
            raw.resize(at.size); // reused buffer: grows only the first times
            posix::preadAll(m_fd.get(), raw.data(), at.size, std::int64_t(at.address), where());
            storedBytes = raw;
        }
        mask = at.filterMask;
        span.setBytes(storedBytes.size());
    } else {
        pipeline::trace::ScopedSpan span("read", std::int64_t(key), 0);
        const std::vector<hsize_t> offset{hsize_t(ci[2] * C[2]), hsize_t(ci[1] * C[1]), hsize_t(ci[0] * C[0])};
        try {
            stored = h5::datasetReadChunk(m_dset.get(), offset, raw, mask, maxStoredBytes(bytes), m_info.name);
        } catch (const InputError&) {
            throw;
        } catch (const Error& e) {
            // HDF5 failing to read the chunk index or a chunk of a file it opened: a checksum
            // or address that does not hold is a corrupt file. Only an I/O error (HDF5 quotes
            // the errno) is a failure of the system.
            if (std::string_view(e.what()).find("errno") != std::string_view::npos) throw;
            throw InputError(std::string(e.what()) + " (corrupt file?)");
        }
        storedBytes = raw;
        span.setBytes(raw.size());
    }
    if (!stored) {
        decoded.assign(bytes, std::byte{0}); // never written: the fill value
        if (m_chunkCheck) m_chunkCheck(ci, m_info.dtype, std::span<const std::byte>(decoded.data(), bytes));
        return;
    }
    m_bytesRead.fetch_add(storedBytes.size(), std::memory_order_relaxed);
    {
        pipeline::trace::ScopedSpan span("decode", std::int64_t(key), bytes);
        try {
            if (m_pipeline.empty()) {
                if (storedBytes.size() != bytes)
                    throw InputError("corrupt chunk: " + std::to_string(storedBytes.size()) + " bytes, expected " + std::to_string(bytes));
                decoded.assign(storedBytes.begin(), storedBytes.end());
            } else {
                decoded.resize(bytes); // (no zero-filling: ChunkAllocator)
                decodeChunk(storedBytes, m_pipeline, mask, elem, bytes, std::span<std::byte>(decoded.data(), bytes));
            }
        } catch (const InputError& e) {
            if (mapped && !m_map.intact()) throw InputError(where() + ": " + kShrank); // decoded zeros, not the file
            throw InputError(where() + ": " + e.what());
        }
        if (mapped && !m_map.intact()) throw InputError(where() + ": " + kShrank);
    }
    m_bytesDecoded.fetch_add(bytes, std::memory_order_relaxed);
    // While the chunk is still in this core's cache (a check of each read box afterwards was
    // another pass over every brick, from memory); a span of its own, so that the decode
    // bound of benchmarks counts decoding alone.
    if (m_chunkCheck) {
        pipeline::trace::ScopedSpan span("check", std::int64_t(key), bytes);
        m_chunkCheck(ci, m_info.dtype, std::span<const std::byte>(decoded.data(), bytes));
    }
}

std::uint64_t Hdf5VolumeSource::chunkKey(const Index3& ci) const noexcept
{
    const Index3& C = *m_info.chunk;
    const Index3 n{(m_info.dims[0] + C[0] - 1) / C[0], (m_info.dims[1] + C[1] - 1) / C[1], 0};
    return std::uint64_t((ci[2] * n[1] + ci[1]) * n[0] + ci[0]);
}

ChunkCache::Ptr Hdf5VolumeSource::decodedChunk(const Index3& ci, bool wait) const
{
    const std::uint64_t key = chunkKey(ci);
    const auto load = [&]() -> ChunkCache::Ptr {
        std::shared_ptr<ChunkCache::Bytes> decoded = m_cache->recycled();
        loadChunk(ci, key, *decoded);
        return decoded;
    };
    return wait ? m_cache->get(key, load) : m_cache->getUnlessLoading(key, load);
}

std::vector<Index3> Hdf5VolumeSource::chunksOf(const Index3& lo, const Index3& count, bool& whole) const
{
    const Index3& C = *m_info.chunk;
    Index3 c0, c1;
    for (int a = 0; a < 3; ++a) {
        c0[a] = lo[a] / C[a];
        c1[a] = (lo[a] + count[a] - 1) / C[a];
    }
    std::vector<Index3> chunks;
    for (std::int64_t z = c0[2]; z <= c1[2]; ++z)
        for (std::int64_t y = c0[1]; y <= c1[1]; ++y)
            for (std::int64_t x = c0[0]; x <= c1[0]; ++x) chunks.push_back({x, y, z});
    // A read of exactly one whole chunk (scans, the brick writer's input) gains nothing from
    // caching it: it decodes into the thread's scratch buffer, skipping the cache's allocation,
    // zero-fill and fresh pages. Bricks read their apron from neighbouring chunks, so their
    // reads span several chunks and keep using the cache.
    whole = chunks.size() == 1;
    for (int a = 0; a < 3 && whole; ++a)
        whole = lo[a] == c0[a] * C[a] && lo[a] + count[a] == std::min((c0[a] + 1) * C[a], m_info.dims[a]);
    return chunks;
}

void Hdf5VolumeSource::prefetch(const Index3& lo, const Index3& count) const
{
    if (!m_fastPath || count[0] <= 0 || count[1] <= 0 || count[2] <= 0) return;
    for (int a = 0; a < 3; ++a)
        if (lo[a] < 0 || lo[a] + count[a] > m_info.dims[a]) return; // read() reports the box
    std::call_once(m_cacheOnce, [&] { m_cache = std::make_unique<ChunkCache>(m_cacheBytes); });
    bool whole = false;
    const std::vector<Index3> chunks = chunksOf(lo, count, whole);
    if (whole) return;
    for (const Index3& ci : chunks) {
        try {
            decodedChunk(ci, false);
        } catch (...) {
            // the read of this box meets the same error and reports it
        }
    }
}

void Hdf5VolumeSource::readStrided(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                                   BlockSink* sink) const
{
    if (!m_fastPath) {
        VolumeSource::readStrided(lo, count, dst, strideY, strideZ, sink);
        return;
    }
    for (int a = 0; a < 3; ++a) VX_CHECK(lo[a] >= 0 && count[a] >= 0 && lo[a] + count[a] <= m_info.dims[a]);
    VX_CHECK(strideY >= count[0] && strideZ >= count[1] * strideY);
    if (count[0] == 0 || count[1] == 0 || count[2] == 0) return;
    readChunked(lo, count, dst, strideY, strideZ, sink);
}

void Hdf5VolumeSource::readChunked(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                                   BlockSink* sink) const
{
    std::call_once(m_cacheOnce, [&] { m_cache = std::make_unique<ChunkCache>(m_cacheBytes); });
    const Index3& C = *m_info.chunk;
    bool wholeChunk = false;
    const std::vector<Index3> chunks = chunksOf(lo, count, wholeChunk);
    const Index3& c0 = chunks.front();
    const std::size_t elem = dtypeSize(m_info.dtype);
    // Slabs of the sink's part depth: each told while it is in cache.
    const auto slabDepth = [&](std::int64_t slices) { return sink && sink->partDepth() > 0 ? std::min(slices, sink->partDepth()) : slices; };
    if (wholeChunk) {
        thread_local ChunkCache::Bytes scratch;
        loadChunk(c0, chunkKey(c0), scratch);
        const std::int64_t depth = slabDepth(count[2]);
        for (std::int64_t z0 = 0; z0 < count[2]; z0 += depth) {
            const std::int64_t z1 = std::min(count[2], z0 + depth);
            if (sink && m_info.dtype == DType::F32 &&
                sink->copy({0, 0, z0}, {count[0], count[1], z1}, reinterpret_cast<const float*>(scratch.data()) + z0 * C[1] * C[0], C[0],
                           C[1] * C[0], dst + z0 * strideZ, strideY, strideZ))
                continue;
            for (std::int64_t z = z0; z < z1; ++z)
                for (std::int64_t y = 0; y < count[1]; ++y)
                    convertToFloat(m_info.dtype,
                                   std::span<const std::byte>(scratch.data() + ((z * C[1] + y) * C[0]) * std::int64_t(elem),
                                                              std::size_t(count[0]) * elem),
                                   std::span<float>(dst + z * strideZ + y * strideY, std::size_t(count[0])));
            if (sink) sink->written({0, 0, z0}, {count[0], count[1], z1});
        }
        return;
    }
    // Each chunk fills a disjoint part of dst, so decode and copy run in parallel. (Callers
    // that must not wait on unrelated work meanwhile isolate the call, as the CUDA batches do.)
    // A chunk that another brick's read is decoding (neighbours share their apron's chunks)
    // is left for a second pass, so that this thread first decodes and copies the others
    // rather than blocking on it.
    std::vector<unsigned char> later(chunks.size(), 0);
    const auto copyChunk = [&](std::size_t i, bool wait) {
        const Index3& ci = chunks[i];
        const ChunkCache::Ptr chunk = decodedChunk(ci, wait);
        if (!chunk) {
            later[i] = 1;
            return;
        }
        Index3 from, to; // overlap of the chunk and the box, absolute voxel indices
        for (int a = 0; a < 3; ++a) {
            from[a] = std::max(lo[a], ci[a] * C[a]);
            to[a] = std::min(lo[a] + count[a], (ci[a] + 1) * C[a]);
        }
        const std::int64_t width = to[0] - from[0];
        const std::int64_t depth = slabDepth(to[2] - from[2]);
        for (std::int64_t z0 = from[2]; z0 < to[2]; z0 += depth) {
            const std::int64_t z1 = std::min(to[2], z0 + depth);
            if (sink && m_info.dtype == DType::F32) {
                const std::int64_t src = ((z0 - ci[2] * C[2]) * C[1] + (from[1] - ci[1] * C[1])) * C[0] + (from[0] - ci[0] * C[0]);
                const std::int64_t out = (z0 - lo[2]) * strideZ + (from[1] - lo[1]) * strideY + (from[0] - lo[0]);
                if (sink->copy({from[0] - lo[0], from[1] - lo[1], z0 - lo[2]}, {to[0] - lo[0], to[1] - lo[1], z1 - lo[2]},
                               reinterpret_cast<const float*>(chunk->data()) + src, C[0], C[1] * C[0], dst + out, strideY, strideZ))
                    continue;
            }
            for (std::int64_t z = z0; z < z1; ++z)
                for (std::int64_t y = from[1]; y < to[1]; ++y) {
                    const std::int64_t src = ((z - ci[2] * C[2]) * C[1] + (y - ci[1] * C[1])) * C[0] + (from[0] - ci[0] * C[0]);
                    const std::int64_t out = (z - lo[2]) * strideZ + (y - lo[1]) * strideY + (from[0] - lo[0]);
                    convertToFloat(m_info.dtype, std::span<const std::byte>(chunk->data() + src * std::int64_t(elem), std::size_t(width) * elem),
                                   std::span<float>(dst + out, std::size_t(width)));
                }
            if (sink) sink->written({from[0] - lo[0], from[1] - lo[1], z0 - lo[2]}, {to[0] - lo[0], to[1] - lo[1], z1 - lo[2]});
        }
    };
    tbb::parallel_for(std::size_t(0), chunks.size(), [&](std::size_t i) { copyChunk(i, false); });
    std::vector<std::size_t> waited;
    for (std::size_t i = 0; i < chunks.size(); ++i)
        if (later[i]) waited.push_back(i);
    if (!waited.empty()) {
        pipeline::trace::ScopedSpan span("chunk-wait", -1, waited.size());
        tbb::parallel_for(std::size_t(0), waited.size(), [&](std::size_t k) { copyChunk(waited[k], true); });
    }
}

// ---------------------------------------------------------------------------------------------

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
    std::mutex m_mutex;               ///< guards m_written, m_writtenCount, m_bytesWritten and m_committed
    std::vector<std::uint8_t> m_written;
    std::int64_t m_writtenCount = 0;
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
    m_written.assign(static_cast<std::size_t>(d[2]), 0);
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
    for (std::int64_t z = z0; z < z0 + nz; ++z) {
        std::uint8_t& w = m_written[static_cast<std::size_t>(z)];
        m_writtenCount += w == 0 ? 1 : 0;
        w = 1;
    }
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
    if (m_writtenCount != m_info.dims[2]) {
        throw Error(m_name + ": commit after writing " + std::to_string(m_writtenCount) + " of " +
                    std::to_string(m_info.dims[2]) + " z-slices");
    }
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

std::unique_ptr<VolumeSource> openHdf5Volume(const std::string& file, const std::string& dataset,
                                             const std::string& name, const OpenOptions& options)
{
    return std::make_unique<Hdf5VolumeSource>(file, dataset, name, options);
}

std::unique_ptr<VolumeWriter> createHdf5Volume(const std::string& file, const std::string& dataset,
                                               const VolumeInfo& info, ExistingFile existing)
{
    return std::make_unique<Hdf5VolumeWriter>(file, dataset, info, existing);
}

void throwMissingDatasetPath(const std::string& file)
{
    constexpr std::size_t kShown = 6;
    std::string message = file + ": an HDF5 file needs a dataset path, e.g. " + file + ":/density";
    std::vector<std::string> volumes; // the 3-D datasets, which are what the user can open
    try {
        h5::Id f = h5::fileOpenReadOnly(file);
        for (const std::string& n : h5::listDatasets(f.get(), 256, file)) {
            h5::Id d = h5::datasetOpen(f.get(), n, H5P_DEFAULT, file);
            h5::Id space = h5::datasetSpace(d.get(), file);
            if (h5::spaceDims(space.get(), file).size() == 3) {
                volumes.push_back(n);
            }
        }
    } catch (const Error&) {
        // Listing is a courtesy; the message stands without it.
    }
    if (!volumes.empty()) {
        message += " (3-D datasets:";
        for (std::size_t i = 0; i < std::min(kShown, volumes.size()); ++i) {
            message += " " + file + ":" + volumes[i];
        }
        message += volumes.size() > kShown ? " ...)" : ")";
    }
    throw InputError(message);
}

} // namespace vx::storage::detail
