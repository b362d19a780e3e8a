/// @file storage/hdf5_util.hpp
/// @brief Thin checked wrappers around the HDF5 C calls storage/ makes (STYLE.md habit 5,
///        after HighFive's bits/h5*_wrapper.hpp), the storage mutex, and an RAII id.
///        Host compilers only; include only from storage/ and its tests (pulls in hdf5.h).
///
/// Error tier: every wrapper throws vx::Error("<context>: H5Xfoo failed: <innermost HDF5
/// error>") when the call reports failure; callers that know the input is at fault (a file
/// that is not HDF5, a missing dataset) check first and throw vx::InputError themselves.
/// Thread-safety: each wrapper holds storageMutex() only around its C call, and turns off
/// HDF5's automatic error printing for the calling thread (the library is built
/// thread-safe on Debian, where that setting is per thread).
#pragma once

#include <hdf5.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <limits>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "storage/volume.hpp"

namespace vx::storage::h5 {

/// The one storage mutex: HDF5 is one big critical section (STYLE.md habit 5). Recursive, so
/// code that must keep several calls together may hold it and still call the wrappers.
std::recursive_mutex& storageMutex();

/// Holds storageMutex() and makes sure HDF5 does not print errors on this thread.
class Lock {
public:
    Lock();
    Lock(const Lock&) = delete;
    Lock& operator=(const Lock&) = delete;

private:
    std::lock_guard<std::recursive_mutex> m_guard;
};

/// The innermost entries of this thread's HDF5 error stack, in one line, then clears it.
/// Call with the Lock held, right after the failing call.
std::string errorStackMessage();

/// The one rule for HDF5 failures on an input: called inside a catch of vx::Error raised while
/// opening or reading a file the user gave, it rethrows an InputError as it is, an Error that
/// quotes an errno (HDF5's I/O errors do: a failure of the system, exit 1) as it is, and any
/// other Error (a checksum, address, link or message that does not hold) as an InputError with
/// the same text: the file is at fault, exit 2.
[[noreturn]] void rethrowAsInputError();

/// A move-only HDF5 identifier that closes itself (H5Idec_ref, under the lock; failures are
/// logged, never thrown, since this runs in destructors).
class Id {
public:
    Id() noexcept = default;
    explicit Id(hid_t id) noexcept : m_id(id) {}
    Id(const Id&) = delete;
    Id& operator=(const Id&) = delete;
    Id(Id&& other) noexcept : m_id(std::exchange(other.m_id, H5I_INVALID_HID)) {}
    Id& operator=(Id&& other) noexcept;
    ~Id() { closeNothrow(); }

    hid_t get() const noexcept { return m_id; }
    explicit operator bool() const noexcept { return m_id >= 0; }
    /// Closes now; @throw vx::Error when HDF5 reports failure (flush errors on files show here).
    void close(std::string_view context);
    /// Closes now; logs a failure to stderr instead of throwing.
    void closeNothrow() noexcept;

private:
    hid_t m_id = H5I_INVALID_HID;
};

// ---- files ----
/// H5Fis_hdf5: true/false; @throw vx::Error if the check itself fails.
bool fileIsHdf5(const std::string& path);
Id fileOpenReadOnly(const std::string& path);
Id fileCreateTruncate(const std::string& path);

// ---- links and objects ----
/// H5Lexists for one path component (parents must exist).
bool linkExists(hid_t loc, const std::string& name, std::string_view context);
Id objectOpen(hid_t loc, const std::string& name, std::string_view context);
/// The file an external link at name (whose parents exist) points into, as stored; nullopt for
/// any other kind of link.
std::optional<std::string> externalLinkFile(hid_t loc, const std::string& name, std::string_view context);
/// H5Iget_type: H5I_DATASET, H5I_GROUP, H5I_DATATYPE, ...
H5I_type_t identifierType(hid_t id) noexcept;
/// Names (with a leading "/") of all datasets below the root, up to maxCount.
std::vector<std::string> listDatasets(hid_t file, std::size_t maxCount, std::string_view context);
/// Paths (with a leading "/") of every link below the root, of any kind (groups, datasets,
/// soft and external links), up to maxCount.
std::vector<std::string> listLinks(hid_t file, std::size_t maxCount, std::string_view context);

// ---- datasets ----
Id datasetOpen(hid_t loc, const std::string& name, hid_t dapl, std::string_view context);
Id datasetCreate(hid_t loc, const std::string& name, hid_t type, hid_t space, hid_t lcpl, hid_t dcpl, hid_t dapl,
                 std::string_view context);
Id datasetSpace(hid_t dset, std::string_view context);
Id datasetType(hid_t dset, std::string_view context);
Id datasetCreatePlist(hid_t dset, std::string_view context);
void datasetRead(hid_t dset, hid_t memType, hid_t memSpace, hid_t fileSpace, void* buf, std::string_view context);
void datasetWrite(hid_t dset, hid_t memType, hid_t memSpace, hid_t fileSpace, const void* buf,
                  std::string_view context);

/// Raw bytes of the chunk whose first element is at offset (dataset order, z y x) as stored:
/// still compressed, with the chunk's filter mask (H5Dget_chunk_storage_size + H5Dread_chunk
/// under one lock: both find the chunk through the chunk index; H5Dget_chunk_info_by_coord,
/// which also gives the address, walks every chunk in HDF5 1.10 (1.1 ms a call at 32768
/// chunks), so it is never used per chunk). Returns false for a chunk never written (all fill
/// value). The stored size is checked before anything is allocated: above maxBytes, or beyond
/// the file's size, is a vx::InputError naming the chunk (corrupt file).
bool datasetReadChunk(hid_t dset, const std::vector<hsize_t>& offset, std::vector<std::byte>& raw,
                      std::uint32_t& filterMask, std::size_t maxBytes, std::string_view context);

// ---- dataspaces ----
Id spaceCreateSimple(const std::vector<hsize_t>& dims, std::string_view context);
/// Rank and extent of a simple dataspace (scalar: rank 0; null: rank -1).
std::vector<hsize_t> spaceDims(hid_t space, std::string_view context);
H5S_class_t spaceClass(hid_t space, std::string_view context);
void spaceSelectHyperslab(hid_t space, const std::vector<hsize_t>& start, const std::vector<hsize_t>& count,
                          std::string_view context);

// ---- datatypes ----
/// The little-endian file type voxstream stores dt as (H5T_STD_U8LE, ..., H5T_IEEE_F64LE).
hid_t fileType(DType dt) noexcept;
H5T_class_t typeClass(hid_t type, std::string_view context);
std::size_t typeSize(hid_t type, std::string_view context);
H5T_sign_t typeSign(hid_t type, std::string_view context);
/// True for the enum h5py writes numpy bool as: a one-byte integer base, members FALSE = 0
/// and TRUE = 1 (read as its 0 and 1).
bool typeIsBoolEnum(hid_t type, std::string_view context);
/// H5Tget_native_type (ascending): the memory type HDF5 reads type into without converting.
Id typeNative(hid_t type, std::string_view context);
/// H5Tget_order: H5T_ORDER_LE, H5T_ORDER_BE, H5T_ORDER_NONE (one-byte types).
H5T_order_t typeOrder(hid_t type, std::string_view context);

// ---- property lists ----
Id plistCreate(hid_t cls, std::string_view context);
void plistSetChunk(hid_t dcpl, const std::vector<hsize_t>& chunk, std::string_view context);
void plistSetChunkCache(hid_t dapl, std::size_t nslots, std::size_t nbytes, double w0, std::string_view context);
void plistSetCreateIntermediateGroup(hid_t lcpl, bool on, std::string_view context);
H5D_layout_t plistLayout(hid_t dcpl, std::string_view context);
std::vector<hsize_t> plistChunk(hid_t dcpl, int rank, std::string_view context);

/// One entry of a dataset's filter pipeline (H5Pget_filter2).
struct FilterInfo {
    H5Z_filter_t id = 0;
    std::string name;               ///< as registered in the file, may be empty
    std::vector<unsigned> cdValues; ///< client data (deflate: level; zstd: level)
};
std::vector<FilterInfo> plistFilters(hid_t dcpl, std::string_view context);
/// H5Pset_efile_prefix: where relative names of external storage resolve ("${ORIGIN}": the
/// folder of the file that holds the dataset).
void plistSetEfilePrefix(hid_t dapl, const std::string& prefix, std::string_view context);
/// The files of a dataset's external storage, as stored (H5Pget_external); empty: none.
std::vector<std::string> plistExternalFiles(hid_t dcpl, std::string_view context);
/// Follows what a virtual dataset reads (dcpl: its creation property list; file: the file
/// that holds it, as named; context names it) before HDF5 reads any of it: every mapping's
/// source file lies inside file's folder unless allowExternal (referencedFile) and is a
/// regular file, every source dataset exists, and sources that are virtual themselves are
/// followed too, at most kMaxVirtualDepth deep, a source that leads back to a dataset on the
/// path refused (HDF5 recurses without end there and overflows the stack). The files read
/// besides `file` are appended to *files. Does nothing for other layouts.
/// @throw vx::InputError naming the dataset and the offending source.
inline constexpr int kMaxVirtualDepth = 8;
void checkVirtualSources(hid_t dcpl, const std::filesystem::path& file, const std::string& dataset,
                         const std::string& context, bool allowExternal, std::vector<std::string>* files);
/// Sets dapl so that HDF5 looks for a virtual dataset's relative source names in the folder of
/// the file that holds it first, where checkVirtualSources looked.
void plistSetVirtualPrefix(hid_t dapl, const std::string& prefix, std::string_view context);

/// A dataset's fill value as `memType` values of `size` bytes (H5Pget_fill_value): what HDF5
/// reads where nothing was written. A fill value left undefined reads as zero bytes, as h5py
/// shows it.
std::vector<std::byte> plistFillValue(hid_t dcpl, hid_t memType, std::size_t size, std::string_view context);

/// Whether a dataset's storage exists (H5Dget_space_status): false for a dataset of which
/// nothing was ever written (contiguous or chunked), which reads as its fill value throughout.
bool datasetAllocated(hid_t dset, std::string_view context);
/// The first element (dataset order, slowest first) of each chunk written, in index order,
/// when there are at most maxCount (H5Dget_num_chunks, H5Dget_chunk_info); nullopt when more:
/// H5Dget_chunk_info walks the index from its start on each call in HDF5 1.10.
std::optional<std::vector<std::vector<hsize_t>>> writtenChunkOffsets(hid_t dset, std::size_t maxCount,
                                                                     std::string_view context);

/// H5Zfilter_avail (may load a plugin from HDF5_PLUGIN_PATH); false when the check fails.
bool filterAvailable(H5Z_filter_t id) noexcept;

// ---- attributes ----
bool attributeExists(hid_t obj, const std::string& name, std::string_view context);
Id attributeOpen(hid_t obj, const std::string& name, std::string_view context);
Id attributeSpace(hid_t attr, std::string_view context);
Id attributeType(hid_t attr, std::string_view context);
void attributeRead(hid_t attr, hid_t memType, void* buf, std::string_view context);
/// Creates (replacing an existing one) a 1-D float64 attribute holding values.
void attributeWriteDoubles(hid_t obj, const std::string& name, const std::vector<double>& values,
                           std::string_view context);

// ---- writing files: checked calls that name the target and say why a write failed ----
//
// Messages are "<target>: cannot write[ <what>]: <reason>", the reason taken from the errno
// HDF5 quotes ("No space left on device") when it quotes one.

/// "File too large" out of HDF5's "... errno = 27, error message = 'File too large' ..."; empty
/// when the message carries no errno (then the HDF5 text itself is the best explanation).
std::string ioReason(const std::string& hdf5Message);

/// @throw vx::Error "<target>: cannot write[ what]: <reason>".
[[noreturn]] void throwWriteError(const std::filesystem::path& target, const std::string& what,
                                  const std::string& hdf5Message);

/// Checks an HDF5 result with the Lock held; failures become throwWriteError.
template <class T> T checkedWrite(T result, const char* call, const std::filesystem::path& target, const std::string& what)
{
    if (result < 0) {
        std::string stack = errorStackMessage();
        if (stack.empty()) {
            stack = std::string(call) + " failed";
        }
        throwWriteError(target, what, stack);
    }
    return result;
}

/// An HDF5 file being written under a temporary name: closed quietly on error paths (the
/// temporary is being removed anyway, and a failing flush must not add lines to the one-line
/// error), checked on success.
class OutputFile {
public:
    OutputFile() = default;
    OutputFile(const OutputFile&) = delete;
    OutputFile& operator=(const OutputFile&) = delete;
    ~OutputFile() { closeQuietly(); }

    /// Creates (truncates) path; target names it in messages. v110: the 1.10 file format,
    /// whose fixed-size chunked datasets get a fixed-array chunk index (O(1) lookups for the
    /// renderer's direct chunk reads); readers then need HDF5 >= 1.10.
    void create(const std::filesystem::path& path, const std::filesystem::path& target, bool v110);
    hid_t get() const noexcept { return m_id; }
    /// Flushes and closes: write errors (disk full) surface here.
    void close(const std::filesystem::path& target);
    void closeQuietly() noexcept;

private:
    hid_t m_id = H5I_INVALID_HID;
};

/// Stops a write before the system refuses it (the file-size limit, a full disk), keeping room
/// for what HDF5 still writes when it closes the file.
///
/// Why not let the write fail: HDF5 before 1.14.1 frees a file whose H5Fclose fails to flush
/// but keeps its id (HDFGroup/hdf5#2291), and a write error from the system leaves dirty
/// metadata no API can discard, so the close fails too. Checked before every write, the
/// failure is ours and the close still succeeds. Free space is checked best effort: another
/// writer may take it meanwhile.
class WriteRoom {
public:
    /// reserve: bytes kept free beyond each write (chunk index, object headers, attributes).
    WriteRoom(const std::filesystem::path& target, std::uint64_t reserve);
    /// With the Lock held, before `bytes` more go to the disk for file (file < 0: before it
    /// exists). @throw vx::Error "<target>: cannot write[ what]: File too large|No space ...".
    void check(hid_t file, std::uint64_t bytes, const std::filesystem::path& target, const std::string& what) const;

private:
    std::filesystem::path m_folder;
    std::uint64_t m_fileLimit = std::numeric_limits<std::uint64_t>::max();
    std::uint64_t m_reserve;
};

/// H5Dwrite_chunk of chunk bytes at voxel lo (x, y, z) with every filter applied (mask 0),
/// after room.check.
void writeChunk(hid_t file, hid_t dset, const Index3& lo, std::span<const std::byte> bytes, const WriteRoom& room,
                const std::filesystem::path& target, const std::string& what);
/// A scalar int64 attribute.
void attributeWriteInt(hid_t obj, const char* name, long long value, const std::filesystem::path& target);
/// A variable-length UTF-8 string attribute (h5py reads it as str).
void attributeWriteString(hid_t obj, const char* name, const std::string& value, const std::filesystem::path& target);
/// A string attribute of either kind (fixed or variable length); nullopt when absent or not a
/// string. @throw vx::Error when HDF5 fails on an attribute that exists.
std::optional<std::string> attributeReadString(hid_t obj, const char* name);

} // namespace vx::storage::h5
