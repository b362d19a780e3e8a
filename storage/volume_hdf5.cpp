// HDF5 back-end, reading: opening a 3-D numeric dataset (checks before trust: path, type,
// shape, chunking, filters, attributes, files it refers to) and hyperslab reads, which HDF5
// converts to float32. Chunks of filters voxstream decodes itself take the fast path in
// hdf5_chunk_reads.cpp; writing is hdf5_writer.cpp.
#include "storage/volume_hdf5.hpp"

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <optional>

#include "pipeline/error.hpp"
#include "pipeline/trace.hpp"
#include "storage/dtype.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::detail {

namespace fs = std::filesystem;

namespace {

constexpr H5Z_filter_t kZstdFilterId = 32015; // registered id of the zstd HDF5 filter plugin
constexpr std::size_t kReadCacheBytes = 64u << 20;
constexpr std::uint64_t kMaxChunkBytes = 256u << 20; ///< largest chunk read (see readLayout)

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

} // namespace

std::size_t chunkCacheSlots(std::size_t cacheBytes, std::size_t chunkBytes)
{
    const std::size_t chunks = cacheBytes / std::max<std::size_t>(chunkBytes, 1);
    return nextPrime(std::clamp<std::size_t>(chunks * 100, 12421, 1000003));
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

namespace {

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

} // namespace

Hdf5VolumeSource::Hdf5VolumeSource(const std::string& file, const std::string& dataset, const std::string& name,
                                   const OpenOptions& options)
    : m_options(options), m_dataset(dataset)
{
    m_info.name = name;
    m_info.format = "hdf5";
    try {
        open(file, dataset);
    } catch (const Error&) {
        h5::rethrowAsInputError();
    }
}

void Hdf5VolumeSource::open(const std::string& file, const std::string& dataset)
{
    const std::string& name = m_info.name;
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
    readFillAndPresence();
    if (!m_keepFd) m_fd.closeNothrow();
}

void Hdf5VolumeSource::readFillAndPresence()
{
    const std::string& name = m_info.name;
    h5::Id dcpl = h5::datasetCreatePlist(m_dset.get(), name);
    const std::size_t elem = dtypeSize(m_info.dtype);
    m_fill = h5::plistFillValue(dcpl.get(), m_memType ? m_memType.get() : memoryType(m_info.dtype), elem, name);
    UnwrittenChunks u;
    convertToFloat(m_info.dtype, m_fill, std::span<float>(&u.fill, 1));
    const H5D_layout_t layout = h5::plistLayout(dcpl.get(), name);
    if (m_time >= 0) return; // (chunks of several time steps: not mapped)
    if (layout != H5D_CHUNKED && layout != H5D_CONTIGUOUS) return; // compact is stored whole; virtual reads its sources
    u.chunk = m_info.chunk.value_or(m_info.dims);
    for (int a = 0; a < 3; ++a) u.grid[a] = (m_info.dims[a] + u.chunk[a] - 1) / u.chunk[a];
    // The index is only consulted here: a corrupt one is left for the reads to report (they
    // name the chunk), and every chunk is read.
    bool allocated = true;
    try {
        allocated = h5::datasetAllocated(m_dset.get(), name);
    } catch (const Error&) {
        return;
    }
    if (!allocated) { // nothing written at all
        m_unwritten = std::move(u);
        return;
    }
    if (layout != H5D_CHUNKED) return;
    if (!m_chunkTable.empty()) {
        for (std::size_t i = 0; i < m_chunkTable.size(); ++i)
            if (m_chunkTable[i].size != 0) u.written.push_back(i);
    } else {
        // HDF5's own index: listed only when few chunks were written (see writtenChunkOffsets).
        constexpr std::size_t kMaxListed = 4096;
        std::optional<std::vector<std::vector<hsize_t>>> offsets;
        try {
            offsets = h5::writtenChunkOffsets(m_dset.get(), kMaxListed, name);
        } catch (const Error&) {
            return;
        }
        if (!offsets) return;
        for (const std::vector<hsize_t>& o : *offsets) {
            if (o.size() != 3) return;
            const Index3 ci{std::int64_t(o[2]) / u.chunk[0], std::int64_t(o[1]) / u.chunk[1], std::int64_t(o[0]) / u.chunk[2]};
            if (ci[0] >= u.grid[0] || ci[1] >= u.grid[1] || ci[2] >= u.grid[2]) return; // not trusted: read everything
            u.written.push_back(std::uint64_t((ci[2] * u.grid[1] + ci[1]) * u.grid[0] + ci[0]));
        }
        std::sort(u.written.begin(), u.written.end());
        u.written.erase(std::unique(u.written.begin(), u.written.end()), u.written.end());
    }
    if (std::int64_t(u.written.size()) < u.chunkCount()) m_unwritten = std::move(u);
}

void Hdf5VolumeSource::checkOtherFiles(const std::string& file)
{
    const std::string& name = m_info.name;
    h5::Id dcpl = h5::datasetCreatePlist(m_dset.get(), name);
    const std::vector<std::string> externalFiles = h5::plistExternalFiles(dcpl.get(), name);
    if (h5::plistLayout(dcpl.get(), name) == H5D_VIRTUAL) {
        h5::checkVirtualSources(dcpl.get(), file, m_dataset, name, m_options.allowExternalFiles, &m_info.files);
        // Relative source names resolve against this file's folder, where they were checked
        // (HDF5 would also try the working directory).
        dcpl = h5::Id();
        m_dset.close(name);
        h5::Id dapl = h5::plistCreate(H5P_DATASET_ACCESS, name);
        h5::plistSetVirtualPrefix(dapl.get(), "${ORIGIN}", name);
        m_dset = h5::datasetOpen(m_file.get(), m_dataset, dapl.get(), name);
        return;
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

void Hdf5VolumeSource::openFile(const std::string& file)
{
    // Opened here first, as every input is (a FIFO would block HDF5's open forever); the
    // descriptor then serves the chunk table's reads.
    m_fileName = file;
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

h5::Id Hdf5VolumeSource::openLinked(const std::string& path)
{
    try {
        return h5::objectOpen(m_file.get(), path, m_info.name);
    } catch (const Error&) {
        // The link exists (checked before): what it leads to does not open.
        throw InputError(m_info.name + ": " + path +
                         " does not open: a loop of soft links, a dangling or external link, or a damaged object header");
    }
}

void Hdf5VolumeSource::checkPath(const std::string& dataset)
{
    const std::string& name = m_info.name;
    // H5Lexists needs every parent to exist and be a group, so walk the path one component
    // at a time.
    std::size_t pos = 0;
    while (pos < dataset.size()) {
        const std::size_t next = dataset.find('/', pos + 1);
        const std::string prefix = dataset.substr(0, next);
        if (prefix.size() > 1 && prefix.back() != '/') {
            if (!h5::linkExists(m_file.get(), prefix, name)) throw InputError(name + ": no such dataset");
            // An external link opens another file: held to the rule for files an input refers to.
            if (const std::optional<std::string> target = h5::externalLinkFile(m_file.get(), prefix, name)) {
                const fs::path path = referencedFile(m_file.get() >= 0 ? fs::path(m_fileName) : fs::path(), *target,
                                                     m_options.allowExternalFiles);
                posix::openInput(path, " (the external link " + prefix + " of " + name + ")");
                m_info.files.push_back(path.string());
            }
            if (next != std::string::npos && next + 1 < dataset.size()) {
                const h5::Id parent = openLinked(prefix);
                if (h5::identifierType(parent.get()) != H5I_GROUP)
                    throw InputError(name + ": " + prefix + " is a " +
                                     (h5::identifierType(parent.get()) == H5I_DATASET ? "dataset" : "named datatype") +
                                     ", not a group");
            }
        }
        if (next == std::string::npos) {
            break;
        }
        pos = next;
    }
    h5::Id obj = openLinked(dataset);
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
    } else if (h5::typeIsBoolEnum(type.get(), name)) {
        // numpy bool through h5py: its bytes are 0 and 1, read as such; HDF5 converts no enum
        // to a number, so hyperslab reads take it as it is stored (m_memType).
        dtype = DType::U8;
        m_memType = h5::typeNative(type.get(), name);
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
    std::vector<hsize_t> dims = h5::spaceDims(space.get(), name);
    if (dims.size() == 4) {
        // (t, z, y, x): one time step is the volume.
        const std::string steps = std::to_string(dims[0]) + " time step" + (dims[0] == 1 ? "" : "s");
        if (!m_options.timeStep)
            throw InputError(name + ": dataset is 4-D (t, z, y, x) with " + steps + ": pick one with --time T (0.." +
                             std::to_string(std::max<hsize_t>(dims[0], 1) - 1) + ")");
        if (*m_options.timeStep < 0 || hsize_t(*m_options.timeStep) >= dims[0])
            throw InputError(name + ": --time " + std::to_string(*m_options.timeStep) + " is not one of its " + steps +
                             (dims[0] ? " (0.." + std::to_string(dims[0] - 1) + ")" : ""));
        m_time = *m_options.timeStep;
        dims.erase(dims.begin());
    } else if (m_options.timeStep) {
        throw InputError(name + ": --time applies to 4-D datasets (t, z, y, x); this one is " + std::to_string(dims.size()) +
                         "-D");
    }
    if (dims.size() != 3) {
        throw InputError(name + ": dataset is " + std::to_string(dims.size()) + "-D, need 3-D (or 4-D with --time)");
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
        const int rank = m_time >= 0 ? 4 : 3;
        std::vector<hsize_t> chunk = h5::plistChunk(dcpl.get(), rank, name);
        if (chunk.size() == std::size_t(rank)) {
            // A 4-D chunk spans time steps too: all of it is read and decoded, so all of it counts.
            std::uint64_t steps = 1;
            if (rank == 4) {
                steps = chunk[0];
                chunk.erase(chunk.begin());
                m_chunkSteps = std::size_t(steps);
                if (steps == 0 || steps > (hsize_t(1) << 32))
                    throw InputError(name + ": chunk shape holds " + std::to_string(steps) + " time steps, not valid");
            }
            // Chunk buffers are sized from these: HDF5 itself bounds a chunk to 2^32 - 1 bytes
            // and each axis to 32 bits, but a crafted file is not held to what HDF5 writes.
            std::uint64_t bytes = dtypeSize(m_info.dtype) * steps;
            if (bytes > kMaxChunkBytes)
                throw InputError(name + ": chunk shape holds " + std::to_string(steps) + " time steps, more than 256 MiB");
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
    // Big-endian chunks are swapped after decoding (loadChunk): voxstream's bounded decoder
    // reads them too.
    m_fastPath = m_info.chunk.has_value() && canDecode(m_pipeline);
    if (m_fastPath) {
        m_info.readPath = "chunks decoded by voxstream";
    } else if (m_info.chunk) {
        m_info.readPath = "HDF5 hyperslabs (a filter voxstream does not decode: slower)";
    } else {
        m_info.readPath = "HDF5 hyperslabs (contiguous)";
    }
    if (m_time >= 0) m_info.readPath += ", time step " + std::to_string(m_time);
    if (m_memType) m_info.readPath += "; h5py bool, read as u8 0 and 1";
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
    const std::size_t elem = dtypeSize(m_info.dtype);
    // HDF5 reads (and decodes, for its own filters) what it stores; the stored values convert
    // to float here, as every other reader's do (convertToFloat).
    m_bytesRead.fetch_add(dst.size() * elem, std::memory_order_relaxed);
    m_bytesDecoded.fetch_add(dst.size() * elem, std::memory_order_relaxed);
    std::vector<hsize_t> start{static_cast<hsize_t>(lo[2]), static_cast<hsize_t>(lo[1]), static_cast<hsize_t>(lo[0])};
    std::vector<hsize_t> extent{static_cast<hsize_t>(count[2]), static_cast<hsize_t>(count[1]), static_cast<hsize_t>(count[0])};
    const std::vector<hsize_t> memExtent = extent;
    if (m_time >= 0) {
        start.insert(start.begin(), hsize_t(m_time));
        extent.insert(extent.begin(), 1);
    }
    try {
        pipeline::trace::ScopedSpan span("read", -1, dst.size() * elem);
        // A fresh file dataspace per call: selections are state, and read() runs on many threads.
        h5::Id fileSpace = h5::datasetSpace(m_dset.get(), name);
        h5::spaceSelectHyperslab(fileSpace.get(), start, extent, name);
        h5::Id memSpace = h5::spaceCreateSimple(memExtent, name);
        const hid_t memType = m_memType ? m_memType.get() : memoryType(m_info.dtype);
        if (m_info.dtype == DType::F32 && !m_memType) {
            h5::datasetRead(m_dset.get(), memType, memSpace.get(), fileSpace.get(), dst.data(), name);
        } else {
            std::vector<std::byte> stored(dst.size() * elem);
            h5::datasetRead(m_dset.get(), memType, memSpace.get(), fileSpace.get(), stored.data(), name);
            convertToFloat(m_info.dtype, stored, dst);
        }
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


std::unique_ptr<VolumeSource> openHdf5Volume(const std::string& file, const std::string& dataset,
                                             const std::string& name, const OpenOptions& options)
{
    return std::make_unique<Hdf5VolumeSource>(file, dataset, name, options);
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
