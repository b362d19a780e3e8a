#include "storage/hdf5_util.hpp"

#include <sys/resource.h>
#include <sys/statvfs.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <limits>

#include "pipeline/error.hpp"
#include "pipeline/trace.hpp"
#include "storage/dtype.hpp"
#include "storage/posix_file.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::h5 {

namespace fs = std::filesystem;

namespace {

/// HDF5's atexit handler closes what is still open, and crashes on a file whose flush failed
/// at H5Fclose (HDF5 before 1.14.1 frees it but keeps its id: HDFGroup/hdf5#2291; a disk that
/// fills up during a write does that). voxstream closes every file it opens itself, and a
/// file still open at exit is a temporary being discarded, so the handler is not installed.
/// H5dont_atexit works only before the library initializes, hence at static initialization.
const bool kNoAtexit = (H5dont_atexit(), true); // (fails only when called twice)

/// Throws vx::Error when an HDF5 call returned a negative value (herr_t, htri_t, hid_t, ...).
/// Must run with the Lock held, right after the call, so the error stack is still its own.
template <class T> T check(T result, const char* call, std::string_view context)
{
    if (result < 0) {
        std::string message(context);
        message += ": ";
        message += call;
        message += " failed";
        const std::string stack = errorStackMessage();
        if (!stack.empty()) {
            message += ": ";
            message += stack;
        }
        throw Error(message);
    }
    return result;
}

Id checkId(hid_t id, const char* call, std::string_view context)
{
    return Id(check(id, call, context));
}

herr_t collectError(unsigned /*n*/, const H5E_error2_t* err, void* data)
{
    auto* entries = static_cast<std::vector<std::string>*>(data);
    std::string entry = err->func_name ? err->func_name : "?";
    entry += "(): ";
    entry += err->desc ? err->desc : "";
    entries->push_back(std::move(entry));
    return 0;
}

/// True when some entry of this thread's HDF5 error stack has exactly this description
/// (the stack is left as it is).
bool errorStackHas(std::string_view desc)
{
    std::vector<std::string> entries;
    H5Ewalk2(H5E_DEFAULT, H5E_WALK_DOWNWARD, collectError, &entries); // failure: no entries, false
    for (const std::string& e : entries) {
        const std::size_t at = e.find("(): ");
        if (at != std::string::npos && std::string_view(e).substr(at + 4) == desc) return true;
    }
    return false;
}

} // namespace

std::recursive_mutex& storageMutex()
{
    static std::recursive_mutex mutex;
    return mutex;
}

Lock::Lock() : m_guard(storageMutex())
{
    // Thread-safe HDF5 keeps the automatic error handler per thread: switch it off once on each
    // thread that calls in, so failures surface only as our exceptions. The return value is not
    // checked: if this fails, the only effect is extra text on stderr.
    thread_local bool silenced = false;
    if (!silenced) {
        H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
        silenced = true;
    }
}

std::string errorStackMessage()
{
    std::vector<std::string> entries;
    // Walking the stack can itself fail only on a corrupt stack; then we report no detail.
    H5Ewalk2(H5E_DEFAULT, H5E_WALK_DOWNWARD, collectError, &entries);
    H5Eclear2(H5E_DEFAULT);
    // Downward: the API call first, the deepest cause last. The API entry and the deepest cause
    // together say what failed and why, in one line.
    std::string message;
    if (!entries.empty()) {
        message = entries.front();
        if (entries.size() > 1) {
            message += " <- " + entries.back();
        }
    }
    return message;
}

void rethrowAsInputError()
{
    try {
        throw;
    } catch (const InputError&) {
        throw;
    } catch (const Error& e) {
        if (std::string_view(e.what()).find("errno") != std::string_view::npos) throw;
        throw InputError(std::string(e.what()) + " (corrupt file?)");
    }
}

Id& Id::operator=(Id&& other) noexcept
{
    if (this != &other) {
        closeNothrow();
        m_id = std::exchange(other.m_id, H5I_INVALID_HID);
    }
    return *this;
}

void Id::close(std::string_view context)
{
    if (m_id < 0) {
        return;
    }
    Lock lock;
    const hid_t id = std::exchange(m_id, H5I_INVALID_HID);
    check(H5Idec_ref(id), "H5Idec_ref", context);
}

void Id::closeNothrow() noexcept
{
    if (m_id < 0) {
        return;
    }
    try {
        Lock lock;
        const hid_t id = std::exchange(m_id, H5I_INVALID_HID);
        if (H5Idec_ref(id) < 0) {
            std::cerr << "voxstream: warning: closing HDF5 object failed: " << errorStackMessage() << '\n';
        }
    } catch (...) {
        // Locking a std::mutex can throw std::system_error; a destructor must not.
        m_id = H5I_INVALID_HID;
    }
}

// ---- files ----

bool fileIsHdf5(const std::string& path)
{
    Lock lock;
    return check(H5Fis_hdf5(path.c_str()), "H5Fis_hdf5", path) > 0;
}

Id fileOpenReadOnly(const std::string& path)
{
    Lock lock;
    return checkId(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), "H5Fopen", path);
}

Id fileCreateTruncate(const std::string& path)
{
    Lock lock;
    return checkId(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT), "H5Fcreate", path);
}

// ---- links and objects ----

bool linkExists(hid_t loc, const std::string& name, std::string_view context)
{
    Lock lock;
    return check(H5Lexists(loc, name.c_str(), H5P_DEFAULT), "H5Lexists", context) > 0;
}

std::optional<std::string> externalLinkFile(hid_t loc, const std::string& name, std::string_view context)
{
    Lock lock;
    H5L_info_t info{};
    check(H5Lget_info(loc, name.c_str(), &info, H5P_DEFAULT), "H5Lget_info", context);
    if (info.type != H5L_TYPE_EXTERNAL) return std::nullopt;
    std::vector<char> value(info.u.val_size + 1, '\0');
    check(H5Lget_val(loc, name.c_str(), value.data(), value.size(), H5P_DEFAULT), "H5Lget_val", context);
    unsigned flags = 0;
    const char* file = nullptr;
    const char* object = nullptr;
    check(H5Lunpack_elink_val(value.data(), info.u.val_size, &flags, &file, &object), "H5Lunpack_elink_val", context);
    return std::string(file ? file : "");
}

Id objectOpen(hid_t loc, const std::string& name, std::string_view context)
{
    Lock lock;
    return checkId(H5Oopen(loc, name.c_str(), H5P_DEFAULT), "H5Oopen", context);
}

H5I_type_t identifierType(hid_t id) noexcept
{
    Lock lock;
    return H5Iget_type(id);
}

namespace {

struct VisitState {
    std::size_t maxCount;
    std::vector<std::string> names;
    bool datasetsOnly = true;
};

herr_t visitLink(hid_t group, const char* name, const H5L_info_t* info, void* data)
{
    auto* state = static_cast<VisitState*>(data);
    if (!state->datasetsOnly) {
        state->names.push_back(std::string("/") + name);
        return state->names.size() >= state->maxCount ? 1 : 0;
    }
    if (info->type != H5L_TYPE_HARD) {
        return 0;
    }
    // H5Oopen + H5Iget_type rather than H5Oget_info_by_name, whose signature changes between
    // HDF5 1.8, 1.10 and 1.12. A failure here skips the link, nothing more.
    const hid_t obj = H5Oopen(group, name, H5P_DEFAULT);
    if (obj >= 0) {
        if (H5Iget_type(obj) == H5I_DATASET) {
            state->names.push_back(std::string("/") + name);
        }
        H5Oclose(obj);
    }
    return state->names.size() >= state->maxCount ? 1 : 0;
}

} // namespace

std::vector<std::string> listDatasets(hid_t file, std::size_t maxCount, std::string_view context)
{
    VisitState state{maxCount, {}};
    Lock lock;
    check(H5Lvisit(file, H5_INDEX_NAME, H5_ITER_INC, visitLink, &state), "H5Lvisit", context);
    H5Eclear2(H5E_DEFAULT); // skipped links may have left entries behind
    return state.names;
}

std::vector<std::string> listLinks(hid_t file, std::size_t maxCount, std::string_view context)
{
    VisitState state{maxCount, {}, false};
    Lock lock;
    check(H5Lvisit(file, H5_INDEX_NAME, H5_ITER_INC, visitLink, &state), "H5Lvisit", context);
    return state.names;
}

// ---- datasets ----

Id datasetOpen(hid_t loc, const std::string& name, hid_t dapl, std::string_view context)
{
    Lock lock;
    return checkId(H5Dopen2(loc, name.c_str(), dapl), "H5Dopen2", context);
}

Id datasetCreate(hid_t loc, const std::string& name, hid_t type, hid_t space, hid_t lcpl, hid_t dcpl, hid_t dapl,
                 std::string_view context)
{
    Lock lock;
    return checkId(H5Dcreate2(loc, name.c_str(), type, space, lcpl, dcpl, dapl), "H5Dcreate2", context);
}

Id datasetSpace(hid_t dset, std::string_view context)
{
    Lock lock;
    return checkId(H5Dget_space(dset), "H5Dget_space", context);
}

Id datasetType(hid_t dset, std::string_view context)
{
    Lock lock;
    return checkId(H5Dget_type(dset), "H5Dget_type", context);
}

Id datasetCreatePlist(hid_t dset, std::string_view context)
{
    Lock lock;
    return checkId(H5Dget_create_plist(dset), "H5Dget_create_plist", context);
}

void datasetRead(hid_t dset, hid_t memType, hid_t memSpace, hid_t fileSpace, void* buf, std::string_view context)
{
    Lock lock;
    check(H5Dread(dset, memType, memSpace, fileSpace, H5P_DEFAULT, buf), "H5Dread", context);
}

void datasetWrite(hid_t dset, hid_t memType, hid_t memSpace, hid_t fileSpace, const void* buf, std::string_view context)
{
    Lock lock;
    check(H5Dwrite(dset, memType, memSpace, fileSpace, H5P_DEFAULT, buf), "H5Dwrite", context);
}

bool datasetReadChunk(hid_t dset, const std::vector<hsize_t>& offset, std::vector<std::byte>& raw,
                      std::uint32_t& filterMask, std::size_t maxBytes, std::string_view context)
{
    // The wait for the one HDF5 lock, as its own span: the caller's "read" span less this is
    // the time under the lock, which serializes every chunk read of the process.
    const std::uint64_t waitStart = pipeline::trace::enabled() ? pipeline::trace::nowNs() : 0;
    Lock lock;
    if (waitStart) pipeline::trace::record("h5-lock-wait", waitStart, pipeline::trace::nowNs());
    hsize_t size = 0;
    if (H5Dget_chunk_storage_size(dset, offset.data(), &size) < 0) {
        // HDF5 1.10 fails for a chunk never written (later versions give 0): that chunk is
        // the fill value, not an error.
        if (errorStackHas("chunk storage is not allocated")) {
            H5Eclear2(H5E_DEFAULT);
            return false;
        }
        check(herr_t(-1), "H5Dget_chunk_storage_size", context);
    }
    if (size == 0) return false;
    const auto where = [&] {
        std::string at = std::string(context) + ": chunk at (";
        for (std::size_t i = offset.size(); i-- > 0;) at += std::to_string(offset[i]) + (i > 0 ? ", " : ")");
        return at;
    };
    if (size > maxBytes) {
        throw InputError(where() + ": the chunk index says " + std::to_string(size) + " stored bytes, more than its " +
                         std::to_string(maxBytes) + " may take (corrupt file)");
    }
    // The index is part of the file: a chunk larger than the file is a truncated or corrupt
    // file, reported as such rather than as whatever the read would fail with (a chunk placed
    // past the end fails in H5Dread_chunk, which the caller reports as corrupt).
    const hid_t file = H5Iget_file_id(dset);
    hsize_t fileSize = 0;
    const herr_t sized = file < 0 ? herr_t(-1) : H5Fget_filesize(file, &fileSize);
    if (file >= 0) H5Idec_ref(file); // only fails for an id that is not ours, which this is
    check(sized, "H5Fget_filesize", context);
    if (size > fileSize) {
        throw InputError(where() + ": the chunk index says " + std::to_string(size) + " stored bytes, more than the file's " +
                         std::to_string(fileSize) + ": truncated or corrupt");
    }
    // Callers pass a buffer they reuse: resize() only grows it the first times (a fresh
    // buffer would be zero-filled and faulted in page by page while the lock is held).
    raw.resize(static_cast<std::size_t>(size));
    std::uint32_t filters = 0;
    check(H5Dread_chunk(dset, H5P_DEFAULT, offset.data(), &filters, raw.data()), "H5Dread_chunk", context);
    filterMask = filters;
    return true;
}

// ---- dataspaces ----

Id spaceCreateSimple(const std::vector<hsize_t>& dims, std::string_view context)
{
    Lock lock;
    return checkId(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr), "H5Screate_simple", context);
}

std::vector<hsize_t> spaceDims(hid_t space, std::string_view context)
{
    Lock lock;
    const int rank = check(H5Sget_simple_extent_ndims(space), "H5Sget_simple_extent_ndims", context);
    std::vector<hsize_t> dims(static_cast<std::size_t>(rank));
    if (rank > 0) {
        check(H5Sget_simple_extent_dims(space, dims.data(), nullptr), "H5Sget_simple_extent_dims", context);
    }
    return dims;
}

H5S_class_t spaceClass(hid_t space, std::string_view context)
{
    Lock lock;
    const H5S_class_t cls = H5Sget_simple_extent_type(space);
    if (cls == H5S_NO_CLASS) {
        check(-1, "H5Sget_simple_extent_type", context);
    }
    return cls;
}

void spaceSelectHyperslab(hid_t space, const std::vector<hsize_t>& start, const std::vector<hsize_t>& count,
                          std::string_view context)
{
    Lock lock;
    check(H5Sselect_hyperslab(space, H5S_SELECT_SET, start.data(), nullptr, count.data(), nullptr),
          "H5Sselect_hyperslab", context);
}

// ---- datatypes ----

H5T_class_t typeClass(hid_t type, std::string_view context)
{
    Lock lock;
    const H5T_class_t cls = H5Tget_class(type);
    if (cls == H5T_NO_CLASS) {
        check(-1, "H5Tget_class", context);
    }
    return cls;
}

std::size_t typeSize(hid_t type, std::string_view context)
{
    Lock lock;
    const std::size_t size = H5Tget_size(type);
    if (size == 0) {
        check(-1, "H5Tget_size", context);
    }
    return size;
}

H5T_sign_t typeSign(hid_t type, std::string_view context)
{
    Lock lock;
    const H5T_sign_t sign = H5Tget_sign(type);
    if (sign == H5T_SGN_ERROR) {
        check(-1, "H5Tget_sign", context);
    }
    return sign;
}

bool typeIsBoolEnum(hid_t type, std::string_view context)
{
    Lock lock;
    if (H5Tget_class(type) != H5T_ENUM || H5Tget_size(type) != 1) return false;
    if (check(H5Tget_nmembers(type), "H5Tget_nmembers", context) != 2) return false;
    const Id base = checkId(H5Tget_super(type), "H5Tget_super", context);
    if (H5Tget_class(base.get()) != H5T_INTEGER) return false;
    for (unsigned i = 0; i < 2; ++i) {
        char* member = H5Tget_member_name(type, i);
        if (member == nullptr) check(-1, "H5Tget_member_name", context);
        const std::string text(member);
        H5free_memory(member);
        std::int8_t value = -1; // in the base type: one byte
        check(H5Tget_member_value(type, i, &value), "H5Tget_member_value", context);
        if (!((text == "FALSE" && value == 0) || (text == "TRUE" && value == 1))) return false;
    }
    return true;
}

Id typeNative(hid_t type, std::string_view context)
{
    Lock lock;
    return checkId(H5Tget_native_type(type, H5T_DIR_ASCEND), "H5Tget_native_type", context);
}

H5T_order_t typeOrder(hid_t type, std::string_view context)
{
    Lock lock;
    const H5T_order_t order = H5Tget_order(type);
    if (order == H5T_ORDER_ERROR) check(-1, "H5Tget_order", context);
    return order;
}

hid_t fileType(DType t) noexcept
{
    switch (t) {
    case DType::U8:
        return H5T_STD_U8LE;
    case DType::I8:
        return H5T_STD_I8LE;
    case DType::U16:
        return H5T_STD_U16LE;
    case DType::I16:
        return H5T_STD_I16LE;
    case DType::U32:
        return H5T_STD_U32LE;
    case DType::I32:
        return H5T_STD_I32LE;
    case DType::F32:
        return H5T_IEEE_F32LE;
    case DType::F64:
        return H5T_IEEE_F64LE;
    }
    return H5T_IEEE_F32LE;
}

// ---- property lists ----

Id plistCreate(hid_t cls, std::string_view context)
{
    Lock lock;
    return checkId(H5Pcreate(cls), "H5Pcreate", context);
}

void plistSetChunk(hid_t dcpl, const std::vector<hsize_t>& chunk, std::string_view context)
{
    Lock lock;
    check(H5Pset_chunk(dcpl, static_cast<int>(chunk.size()), chunk.data()), "H5Pset_chunk", context);
}

void plistSetChunkCache(hid_t dapl, std::size_t nslots, std::size_t nbytes, double w0, std::string_view context)
{
    Lock lock;
    check(H5Pset_chunk_cache(dapl, nslots, nbytes, w0), "H5Pset_chunk_cache", context);
}

void plistSetCreateIntermediateGroup(hid_t lcpl, bool on, std::string_view context)
{
    Lock lock;
    check(H5Pset_create_intermediate_group(lcpl, on ? 1u : 0u), "H5Pset_create_intermediate_group", context);
}

H5D_layout_t plistLayout(hid_t dcpl, std::string_view context)
{
    Lock lock;
    const H5D_layout_t layout = H5Pget_layout(dcpl);
    if (layout < 0) {
        check(-1, "H5Pget_layout", context);
    }
    return layout;
}

std::vector<hsize_t> plistChunk(hid_t dcpl, int rank, std::string_view context)
{
    std::vector<hsize_t> chunk(static_cast<std::size_t>(rank));
    Lock lock;
    const int got = check(H5Pget_chunk(dcpl, rank, chunk.data()), "H5Pget_chunk", context);
    chunk.resize(static_cast<std::size_t>(std::min(got, rank)));
    return chunk;
}

std::vector<FilterInfo> plistFilters(hid_t dcpl, std::string_view context)
{
    Lock lock;
    const int n = check(H5Pget_nfilters(dcpl), "H5Pget_nfilters", context);
    std::vector<FilterInfo> filters;
    for (int i = 0; i < n; ++i) {
        unsigned flags = 0;
        unsigned config = 0;
        std::vector<unsigned> cd(16);
        std::size_t ncd = cd.size();
        char name[256] = {};
        const H5Z_filter_t id =
            H5Pget_filter2(dcpl, static_cast<unsigned>(i), &flags, &ncd, cd.data(), sizeof name, name, &config);
        check(id, "H5Pget_filter2", context);
        cd.resize(std::min(ncd, cd.size()));
        filters.push_back(FilterInfo{id, name, std::move(cd)});
    }
    return filters;
}

void plistSetEfilePrefix(hid_t dapl, const std::string& prefix, std::string_view context)
{
    Lock lock;
    check(H5Pset_efile_prefix(dapl, prefix.c_str()), "H5Pset_efile_prefix", context);
}

std::vector<std::string> plistExternalFiles(hid_t dcpl, std::string_view context)
{
    Lock lock;
    const int n = check(H5Pget_external_count(dcpl), "H5Pget_external_count", context);
    std::vector<std::string> names;
    for (int i = 0; i < n; ++i) {
        std::vector<char> name(4096, '\0');
        off_t offset = 0;
        hsize_t size = 0;
        check(H5Pget_external(dcpl, unsigned(i), name.size(), name.data(), &offset, &size), "H5Pget_external", context);
        name.back() = '\0';
        names.emplace_back(name.data());
    }
    return names;
}

namespace {

/// "/a/b" for "a//b/": how HDF5 resolves a virtual source's dataset name (from the root).
std::string absoluteName(const std::string& name)
{
    std::string out;
    for (std::size_t i = 0; i < name.size();) {
        const std::size_t j = std::min(name.find('/', i), name.size());
        if (j > i) out.append(1, '/').append(name, i, j - i);
        i = j + 1;
    }
    return out.empty() ? "/" : out;
}

std::string virtualString(hid_t dcpl, std::size_t i, bool file, std::string_view context)
{
    const auto get = [&](char* buf, std::size_t size) {
        return file ? H5Pget_virtual_filename(dcpl, i, buf, size) : H5Pget_virtual_dsetname(dcpl, i, buf, size);
    };
    const char* call = file ? "H5Pget_virtual_filename" : "H5Pget_virtual_dsetname";
    const ssize_t length = check(get(nullptr, 0), call, context);
    std::string text(std::size_t(length) + 1, '\0');
    check(get(text.data(), text.size()), call, context);
    text.resize(std::size_t(length));
    return text;
}

struct VirtualWalk {
    const std::string& context;
    bool allowExternal;
    std::vector<std::string>* files;
    std::vector<std::string> path; ///< "canonical file:/dataset" from the top down to here
    std::size_t mappings = 0;
};

/// More mappings than this in all are refused: each opens a file and a dataset here.
constexpr std::size_t kMaxVirtualMappings = 4096;

void walkVirtual(hid_t dcpl, const fs::path& file, VirtualWalk& walk)
{
    std::vector<std::pair<std::string, std::string>> sources; // (file as stored, dataset)
    {
        Lock lock;
        if (check(H5Pget_layout(dcpl), "H5Pget_layout", walk.context) != H5D_VIRTUAL) return;
        std::size_t n = 0;
        check(H5Pget_virtual_count(dcpl, &n), "H5Pget_virtual_count", walk.context);
        for (std::size_t i = 0; i < n; ++i) {
            if (++walk.mappings > kMaxVirtualMappings)
                throw InputError(walk.context + ": a virtual dataset of more than " + std::to_string(kMaxVirtualMappings) +
                                 " mappings");
            sources.emplace_back(virtualString(dcpl, i, true, walk.context), virtualString(dcpl, i, false, walk.context));
        }
    }
    if (int(walk.path.size()) > kMaxVirtualDepth)
        throw InputError(walk.context + ": virtual dataset sources nest more than " + std::to_string(kMaxVirtualDepth) +
                         " deep");
    // HDF5_VDS_PREFIX, when set, is where HDF5 looks for relative names first.
    const char* env = std::getenv("HDF5_VDS_PREFIX");
    for (const auto& [storedFile, storedName] : sources) {
        const std::string shown = printableText(storedFile) + ":" + printableText(storedName);
        // printf-style names (%b: one source per block of an unlimited dataset) name files
        // and datasets that HDF5 makes up as it reads: none of them can be checked here.
        if (storedFile.find('%') != std::string::npos || storedName.find('%') != std::string::npos)
            throw InputError(walk.context + ": a virtual dataset whose source " + shown +
                             " is a printf-style pattern (not supported)");
        fs::path source = file;
        if (storedFile != ".") {
            fs::path named(storedFile);
            if (!named.is_absolute() && env && *env) {
                std::string prefix = env;
                const fs::path folder = file.has_parent_path() ? file.parent_path() : fs::path(".");
                if (prefix.rfind("${ORIGIN}", 0) == 0) prefix = folder.string() + prefix.substr(9);
                named = fs::absolute(fs::path(prefix) / named);
            }
            try {
                source = detail::referencedFile(file, named, walk.allowExternal);
            } catch (const InputError& e) { // said of the dataset, not of the file alone
                const std::string why = e.what(), prefix = file.string() + ": ";
                throw InputError(walk.context + ": virtual dataset source: " +
                                 (why.rfind(prefix, 0) == 0 ? why.substr(prefix.size()) : why));
            }
            posix::openInput(source, " (a source of the virtual dataset " + walk.context + ")");
            if (walk.files) walk.files->push_back(source.string());
        }
        std::error_code ec;
        const fs::path canonical = fs::weakly_canonical(source, ec);
        const std::string key = (ec ? source : canonical).string() + ":" + absoluteName(storedName);
        if (std::find(walk.path.begin(), walk.path.end(), key) != walk.path.end())
            throw InputError(walk.context + ": a virtual dataset that reads itself (its source " + shown +
                             " leads back to it)");
        if (!fileIsHdf5(source.string()))
            throw InputError(walk.context + ": the virtual dataset's source " + shown + " is not an HDF5 file");
        Id f = fileOpenReadOnly(source.string());
        const std::string name = absoluteName(storedName);
        // Each parent must exist and be a group before H5Lexists may look inside it.
        bool exists = true;
        for (std::size_t at = name.find('/', 1); exists; at = name.find('/', at + 1)) {
            const std::string prefix = name.substr(0, at);
            Lock lock;
            const htri_t found = prefix.size() > 1 ? H5Lexists(f.get(), prefix.c_str(), H5P_DEFAULT) : 1;
            if (found < 0) H5Eclear2(H5E_DEFAULT);
            exists = found > 0;
            if (exists && at != std::string::npos) {
                const Id group(H5Oopen(f.get(), prefix.c_str(), H5P_DEFAULT));
                exists = group && H5Iget_type(group.get()) == H5I_GROUP;
                if (!group) H5Eclear2(H5E_DEFAULT);
            }
            if (at == std::string::npos) break;
        }
        if (!exists) throw InputError(walk.context + ": the virtual dataset's source " + shown + " does not exist");
        Id dset;
        Id sourceDcpl;
        {
            Lock lock;
            dset = Id(H5Dopen2(f.get(), name.c_str(), H5P_DEFAULT));
            if (!dset) {
                H5Eclear2(H5E_DEFAULT);
                throw InputError(walk.context + ": the virtual dataset's source " + shown + " is not a dataset");
            }
            sourceDcpl = checkId(H5Dget_create_plist(dset.get()), "H5Dget_create_plist", walk.context);
        }
        walk.path.push_back(key);
        walkVirtual(sourceDcpl.get(), source, walk);
        walk.path.pop_back();
    }
}

} // namespace

void checkVirtualSources(hid_t dcpl, const fs::path& file, const std::string& dataset, const std::string& context,
                         bool allowExternal, std::vector<std::string>* files)
{
    VirtualWalk walk{context, allowExternal, files, {}, 0};
    std::error_code ec;
    const fs::path canonical = fs::weakly_canonical(file, ec);
    walk.path.push_back((ec ? file : canonical).string() + ":" + absoluteName(dataset));
    walkVirtual(dcpl, file, walk);
}

void plistSetVirtualPrefix(hid_t dapl, const std::string& prefix, std::string_view context)
{
    Lock lock;
    check(H5Pset_virtual_prefix(dapl, prefix.c_str()), "H5Pset_virtual_prefix", context);
}

std::vector<std::byte> plistFillValue(hid_t dcpl, hid_t memType, std::size_t size, std::string_view context)
{
    std::vector<std::byte> value(size, std::byte{0});
    Lock lock;
    H5D_fill_value_t status = H5D_FILL_VALUE_UNDEFINED;
    check(H5Pfill_value_defined(dcpl, &status), "H5Pfill_value_defined", context);
    if (status != H5D_FILL_VALUE_UNDEFINED) check(H5Pget_fill_value(dcpl, memType, value.data()), "H5Pget_fill_value", context);
    return value;
}

bool datasetAllocated(hid_t dset, std::string_view context)
{
    Lock lock;
    H5D_space_status_t status = H5D_SPACE_STATUS_ERROR;
    check(H5Dget_space_status(dset, &status), "H5Dget_space_status", context);
    return status != H5D_SPACE_STATUS_NOT_ALLOCATED;
}

std::optional<std::vector<std::vector<hsize_t>>> writtenChunkOffsets(hid_t dset, std::size_t maxCount, std::string_view context)
{
    Lock lock;
    // (HDF5 1.10 takes no H5S_ALL for the dataspace here)
    const Id space = checkId(H5Dget_space(dset), "H5Dget_space", context);
    hsize_t n = 0;
    check(H5Dget_num_chunks(dset, space.get(), &n), "H5Dget_num_chunks", context);
    if (n > maxCount) return std::nullopt;
    const int rank = check(H5Sget_simple_extent_ndims(space.get()), "H5Sget_simple_extent_ndims", context);
    std::vector<std::vector<hsize_t>> offsets;
    for (hsize_t i = 0; i < n; ++i) {
        std::vector<hsize_t> offset(std::size_t(std::max(rank, 1)), 0);
        unsigned mask = 0;
        haddr_t addr = 0;
        hsize_t size = 0;
        check(H5Dget_chunk_info(dset, space.get(), i, offset.data(), &mask, &addr, &size), "H5Dget_chunk_info", context);
        offsets.push_back(std::move(offset));
    }
    return offsets;
}

bool filterAvailable(H5Z_filter_t id) noexcept
{
    try {
        Lock lock;
        const htri_t avail = H5Zfilter_avail(id);
        if (avail < 0) {
            H5Eclear2(H5E_DEFAULT);
        }
        return avail > 0;
    } catch (...) {
        return false;
    }
}

// ---- attributes ----

bool attributeExists(hid_t obj, const std::string& name, std::string_view context)
{
    Lock lock;
    return check(H5Aexists(obj, name.c_str()), "H5Aexists", context) > 0;
}

Id attributeOpen(hid_t obj, const std::string& name, std::string_view context)
{
    Lock lock;
    return checkId(H5Aopen(obj, name.c_str(), H5P_DEFAULT), "H5Aopen", context);
}

Id attributeSpace(hid_t attr, std::string_view context)
{
    Lock lock;
    return checkId(H5Aget_space(attr), "H5Aget_space", context);
}

Id attributeType(hid_t attr, std::string_view context)
{
    Lock lock;
    return checkId(H5Aget_type(attr), "H5Aget_type", context);
}

void attributeRead(hid_t attr, hid_t memType, void* buf, std::string_view context)
{
    Lock lock;
    check(H5Aread(attr, memType, buf), "H5Aread", context);
}

void attributeWriteDoubles(hid_t obj, const std::string& name, const std::vector<double>& values,
                           std::string_view context)
{
    if (attributeExists(obj, name, context)) {
        Lock lock;
        check(H5Adelete(obj, name.c_str()), "H5Adelete", context);
    }
    Id space = spaceCreateSimple({static_cast<hsize_t>(values.size())}, context);
    Lock lock;
    Id attr = checkId(H5Acreate2(obj, name.c_str(), H5T_IEEE_F64LE, space.get(), H5P_DEFAULT, H5P_DEFAULT),
                      "H5Acreate2", context);
    check(H5Awrite(attr.get(), H5T_NATIVE_DOUBLE, values.data()), "H5Awrite", context);
    attr.close(context);
}


// ---- writing files ----

std::string ioReason(const std::string& hdf5Message)
{
    const std::size_t at = hdf5Message.find("errno = ");
    if (at == std::string::npos) {
        return {};
    }
    const int code = std::atoi(hdf5Message.c_str() + at + 8);
    return code > 0 ? std::string(std::strerror(code)) : std::string();
}

void throwWriteError(const fs::path& target, const std::string& what, const std::string& hdf5Message)
{
    const std::string reason = ioReason(hdf5Message);
    throw Error(target.string() + ": cannot write" + (what.empty() ? "" : " " + what) + ": " +
                (reason.empty() ? hdf5Message : reason));
}

void OutputFile::create(const fs::path& path, const fs::path& target, bool v110)
{
    Lock lock;
    const Id fapl(checkedWrite(H5Pcreate(H5P_FILE_ACCESS), "H5Pcreate", target, ""));
    if (v110) {
        checkedWrite(H5Pset_libver_bounds(fapl.get(), H5F_LIBVER_V110, H5F_LIBVER_V110), "H5Pset_libver_bounds", target, "");
    }
    m_id = checkedWrite(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl.get()), "H5Fcreate", target, "");
}

void OutputFile::close(const fs::path& target)
{
    Lock lock;
    const hid_t id = std::exchange(m_id, H5I_INVALID_HID);
    checkedWrite(H5Fclose(id), "H5Fclose", target, "");
}

void OutputFile::closeQuietly() noexcept
{
    if (m_id < 0) {
        return;
    }
    try {
        Lock lock;
        H5Fclose(std::exchange(m_id, H5I_INVALID_HID)); // result unchecked: see the class comment
        H5Eclear2(H5E_DEFAULT);
    } catch (...) {
        m_id = H5I_INVALID_HID;
    }
}

WriteRoom::WriteRoom(const fs::path& target, std::uint64_t reserve) : m_reserve(reserve)
{
    m_folder = target.parent_path().empty() ? fs::path(".") : target.parent_path();
    struct rlimit rl {};
    if (::getrlimit(RLIMIT_FSIZE, &rl) == 0 && rl.rlim_cur != RLIM_INFINITY) {
        m_fileLimit = static_cast<std::uint64_t>(rl.rlim_cur);
    }
}

void WriteRoom::check(hid_t file, std::uint64_t bytes, const fs::path& target, const std::string& what) const
{
    hsize_t size = 0;
    if (file >= 0 && H5Fget_filesize(file, &size) < 0) {
        H5Eclear2(H5E_DEFAULT);
        return; // no size, no check: the write itself will report a failure
    }
    const std::uint64_t after = static_cast<std::uint64_t>(size) + bytes + m_reserve;
    const std::string where = target.string() + ": cannot write" + (what.empty() ? "" : " " + what) + ": ";
    if (after > m_fileLimit) {
        throw Error(where + std::strerror(EFBIG) + " (the file size limit is " + sizeText(m_fileLimit) + ", the file needs more)");
    }
    struct statvfs fsStat {};
    if (::statvfs(m_folder.c_str(), &fsStat) == 0) {
        const std::uint64_t free = static_cast<std::uint64_t>(fsStat.f_bavail) * fsStat.f_frsize;
        if (bytes + m_reserve > free) {
            throw Error(where + std::strerror(ENOSPC) + " (" + sizeText(free) + " free in " + m_folder.string() + ")");
        }
    }
}

void writeChunk(hid_t file, hid_t dset, const Index3& lo, std::span<const std::byte> bytes, const WriteRoom& room,
                const fs::path& target, const std::string& what)
{
    const hsize_t offset[3] = {static_cast<hsize_t>(lo[2]), static_cast<hsize_t>(lo[1]), static_cast<hsize_t>(lo[0])};
    Lock lock;
    room.check(file, bytes.size(), target, what);
    // Filter mask 0: every filter of the pipeline (shuffle, zstd) was applied, by the caller.
    checkedWrite(H5Dwrite_chunk(dset, H5P_DEFAULT, 0, offset, bytes.size(), bytes.data()), "H5Dwrite_chunk", target, what);
}

void attributeWriteInt(hid_t obj, const char* name, long long value, const fs::path& target)
{
    Lock lock;
    Id space(checkedWrite(H5Screate(H5S_SCALAR), "H5Screate", target, name));
    Id attr(checkedWrite(H5Acreate2(obj, name, H5T_STD_I64LE, space.get(), H5P_DEFAULT, H5P_DEFAULT), "H5Acreate2", target,
                         name));
    checkedWrite(H5Awrite(attr.get(), H5T_NATIVE_LLONG, &value), "H5Awrite", target, name);
}

void attributeWriteString(hid_t obj, const char* name, const std::string& value, const fs::path& target)
{
    Lock lock;
    Id space(checkedWrite(H5Screate(H5S_SCALAR), "H5Screate", target, name));
    Id type(checkedWrite(H5Tcopy(H5T_C_S1), "H5Tcopy", target, name));
    checkedWrite(H5Tset_size(type.get(), H5T_VARIABLE), "H5Tset_size", target, name);
    checkedWrite(H5Tset_cset(type.get(), H5T_CSET_UTF8), "H5Tset_cset", target, name);
    Id attr(checkedWrite(H5Acreate2(obj, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), "H5Acreate2", target,
                         name));
    const char* text = value.c_str();
    checkedWrite(H5Awrite(attr.get(), type.get(), &text), "H5Awrite", target, name);
}

std::optional<std::string> attributeReadString(hid_t obj, const char* name)
{
    if (!attributeExists(obj, name, name)) {
        return std::nullopt;
    }
    Id attr = attributeOpen(obj, name, name);
    Id type = attributeType(attr.get(), name);
    if (typeClass(type.get(), name) != H5T_STRING) {
        return std::nullopt;
    }
    Lock lock;
    if (H5Tis_variable_str(type.get()) > 0) {
        Id mem(H5Tcopy(H5T_C_S1));
        if (!mem || H5Tset_size(mem.get(), H5T_VARIABLE) < 0) {
            return std::nullopt;
        }
        H5Tset_cset(mem.get(), H5Tget_cset(type.get())); // a failure leaves ASCII, which still converts
        char* text = nullptr;
        if (H5Aread(attr.get(), mem.get(), &text) < 0 || text == nullptr) {
            H5Eclear2(H5E_DEFAULT);
            return std::nullopt;
        }
        std::string value(text);
        H5free_memory(text);
        return value;
    }
    const std::size_t size = H5Tget_size(type.get());
    std::string value(size, '\0');
    if (size == 0 || H5Aread(attr.get(), type.get(), value.data()) < 0) {
        H5Eclear2(H5E_DEFAULT);
        return std::nullopt;
    }
    value.resize(std::strlen(value.c_str()));
    return value;
}

} // namespace vx::storage::h5
