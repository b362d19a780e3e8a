/// @file storage/volume.hpp
/// @brief Volume inputs and outputs: HDF5 datasets and raw files with a JSON sidecar.
///        Host compilers only.
///
/// Conventions (README "Conventions"): voxel (i, j, k) = (x, y, z) sits at
/// origin + (i, j, k) * spacing; HDF5 datasets are stored (z, y, x) with x fastest;
/// every Index3 / spacing / origin here is ordered (x, y, z).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace vx::storage {

using Index3 = std::array<std::int64_t, 3>; ///< (x, y, z)
using Vec3d = std::array<double, 3>;        ///< (x, y, z)

enum class DType : std::uint8_t { U8, I8, U16, I16, U32, I32, F32, F64 };

/// "u8", "i8", "u16", "i16", "u32", "i32", "f32", "f64".
std::string_view dtypeName(DType t) noexcept;
std::size_t dtypeSize(DType t) noexcept;
/// Accepts the names above (and "uint8", "float32", ... as numpy spells them).
/// @throw vx::InputError naming the text when it is none of them.
DType parseDType(std::string_view text);

struct VolumeInfo {
    Index3 dims{0, 0, 0};
    DType dtype = DType::F32;
    Vec3d spacing{1.0, 1.0, 1.0};
    Vec3d origin{0.0, 0.0, 0.0};
    std::optional<Index3> chunk;                        ///< chunk shape (x, y, z) if chunked
    std::vector<std::string> filters;                   ///< e.g. "deflate(1)", "shuffle", "zstd(3)"
    std::optional<std::pair<double, double>> valueRange; ///< from an attribute/sidecar, if stored
    std::string name;                                   ///< what the user named: "f.h5:/density"
    std::string readPath;                               ///< how read() gets voxels, for info/notes
    std::string format;                                 ///< "hdf5", "brick store", "raw", "nrrd", "npy"
    /// Every file the volume reads besides the one named (a raw file behind its sidecar, the
    /// sidecar beside a raw file, a detached NRRD data file, HDF5 external storage): outputs
    /// must not overwrite them.
    std::vector<std::string> files;

    std::int64_t voxelCount() const noexcept { return dims[0] * dims[1] * dims[2]; }
};

/// What a source knows of its voxels without reading them: the chunks of an HDF5 dataset that
/// were never written hold its fill value, and the chunk index says which those are.
struct UnwrittenChunks {
    Index3 chunk{0, 0, 0}; ///< chunk shape (x, y, z); the whole volume for unallocated contiguous storage
    Index3 grid{0, 0, 0};  ///< chunks per axis
    float fill = 0;        ///< what every voxel of an unwritten chunk reads as
    std::vector<std::uint64_t> written; ///< linear indices ((z * ny + y) * nx + x) of the chunks written, sorted

    bool isWritten(const Index3& ci) const noexcept;
    std::int64_t chunkCount() const noexcept { return grid[0] * grid[1] * grid[2]; }
};

/// A readable 3-D scalar volume. Implementations are thread-safe: read() may be called from
/// many threads at once (HDF5 calls are serialized inside behind one storage mutex).
class VolumeSource {
public:
    virtual ~VolumeSource() = default;
    virtual const VolumeInfo& info() const noexcept = 0;
    /// Reads voxels [lo, lo + count) converted to float32 into dst, x fastest then y then z;
    /// dst.size() == count[0] * count[1] * count[2]. The box must lie inside dims.
    /// @throw vx::InputError when the file turns out corrupt, vx::Error on I/O failure.
    virtual void read(const Index3& lo, const Index3& count, std::span<float> dst) const = 0;
    /// Told of the parts of a readStrided box as they are written: sub-boxes [from, to) of the
    /// box (relative to its lo) that together cover it once, each from the thread that wrote
    /// it, right after, while its voxels are in that thread's cache (a pass over the whole box
    /// afterwards reads it back from memory). Parts may arrive concurrently.
    class BlockSink {
    public:
        virtual void written(const Index3& from, const Index3& to) = 0;
        /// Parts at most this many slices deep (0: any), so that each is still in the writer's
        /// cache when it is told (a chunk's whole part, 1 MiB of floats written strided beside
        /// the 1 MiB read, no longer is).
        virtual std::int64_t partDepth() const noexcept { return 0; }
        /// Offered instead of copying a part of float voxels and then calling written(): the
        /// sink copies the rows of [from, to) from src (at `from`; rows srcY floats apart,
        /// slices srcZ) to dst (at `from` in the read's layout) itself, so that what it works
        /// out rides on the copy instead of a second pass. false: it declines, and the reader
        /// copies and calls written().
        virtual bool copy(const Index3& from, const Index3& to, const float* src, std::int64_t srcY, std::int64_t srcZ, float* dst,
                          std::int64_t dstY, std::int64_t dstZ)
        {
            (void)from, (void)to, (void)src, (void)srcY, (void)srcZ, (void)dst, (void)dstY, (void)dstZ;
            return false;
        }

    protected:
        ~BlockSink() = default;
    };
    /// As read(), into rows of count[0] voxels at dst + y * strideY + z * strideZ (strideY >=
    /// count[0], strideZ >= count[1] * strideY): straight into a caller's padded layout (the
    /// CUDA staging) instead of through a copy. The default reads densely, then copies, and
    /// tells sink (if any) of the whole box; chunked HDF5 tells it of each chunk's part, in
    /// slabs of sink->partDepth() slices.
    virtual void readStrided(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                             BlockSink* sink) const;

    /// What read() has done so far (all threads).
    struct IoCounters {
        std::uint64_t bytesRead = 0;    ///< from the file, as stored (compressed)
        std::uint64_t bytesDecoded = 0; ///< after decoding, in the stored dtype
        std::uint64_t cacheHits = 0;    ///< chunks found decoded in the chunk cache
        std::uint64_t cacheMisses = 0;
    };
    virtual IoCounters ioCounters() const { return {}; }
    /// The chunks known unwritten (nullptr: nothing is known, every voxel must be read).
    virtual const UnwrittenChunks* unwrittenChunks() const noexcept { return nullptr; }
    /// Bytes the source may keep in its chunk cache (sources without one have nothing to
    /// bound). Call before the first read().
    virtual void setCacheCapacity(std::size_t bytes) { (void)bytes; }
    /// Runs on each chunk a source decodes itself, with the chunk's index in the chunk grid and
    /// its values as stored (the whole chunk: voxels past dims at the volume's far faces
    /// included), before any read sees them; it throws to refuse the chunk.
    using ChunkCheck = std::function<void(const Index3& chunk, DType dtype, std::span<const std::byte> values)>;
    /// Installs check for every chunk decoded from now on (call before the first read()).
    /// false: this source decodes no chunks of its own (HDF5 filters them, or none are stored).
    virtual bool setChunkCheck(ChunkCheck check)
    {
        (void)check;
        return false;
    }
    /// The bytes setCacheCapacity() allowed (0: no chunk cache, prefetch() does nothing).
    virtual std::size_t cacheCapacity() const noexcept { return 0; }
    /// Decodes into the chunk cache what read() of this box will need, so that the read
    /// finds it ready: chunks cached or being decoded by another caller are skipped. Errors
    /// are left for read() to report. Sources without a chunk cache do nothing.
    virtual void prefetch(const Index3& lo, const Index3& count) const
    {
        (void)lo;
        (void)count;
    }
};


/// How chunks of an HDF5 dataset whose chunk index voxstream reads itself are read (the
/// paths give the same values; benchmarks and tests compare them).
enum class ChunkReads : std::uint8_t {
    Mapped, ///< from the file mapped read-only, no HDF5 call (the default)
    Pread,  ///< one pread per chunk, no HDF5 call
    Locked, ///< H5Dread_chunk under the HDF5 lock, as for indexes voxstream does not read
};

/// How to open an input.
struct OpenOptions {
    /// A raw file that has no JSON sidecar: its dims and dtype.
    std::optional<Index3> dims;
    std::optional<DType> dtype;
    /// Files an input refers to (a sidecar's "file", an NRRD "data file", HDF5 external
    /// storage) must lie inside the input's own folder once symlinks are resolved, unless this
    /// is set (`--allow-external-files`): a file the user did not name is read only from
    /// beside the one they did.
    bool allowExternalFiles = false;
    ChunkReads chunkReads = ChunkReads::Mapped;
    /// A 4-D HDF5 dataset (t, z, y, x): the time step read as the volume (`--time T`). Set for
    /// any other input, or unset for a 4-D one, it is an InputError naming what applies.
    std::optional<std::int64_t> timeStep;
};

/// Opens "file.h5:/path/to/dataset", "file.json" (a raw sidecar), or a raw file (with
/// "file.json"/"file.raw.json" beside it, or OpenOptions dims+dtype).
/// Validates before trusting: 3-D numeric dataset, sizes that fit in memory arithmetic,
/// raw file size == product(dims) * dtype size, regular files only (a FIFO is refused, not
/// waited on), referenced files inside the input's folder (OpenOptions::allowExternalFiles).
/// @throw vx::InputError with a one-line message naming the input.
std::unique_ptr<VolumeSource> openVolume(std::string_view spec, const OpenOptions& options = {});

/// The value every voxel of the box holds when the source knows it without reading (each chunk
/// the box touches was never written: the fill value); nullopt otherwise.
std::optional<float> uniformValue(const VolumeSource& source, const Index3& lo, const Index3& count);

/// [min, max] over all finite voxels (NaN and +-Inf ignored). Uses info().valueRange when the
/// file stores one; otherwise streams the volume in z-slabs of at most maxSlabBytes, in parallel.
/// Chunks the source knows unwritten (unwrittenChunks) are not read: they add the fill value.
/// Returns {0, 0} for a volume without finite values.
std::pair<double, double> valueRange(const VolumeSource& source, std::size_t maxSlabBytes = 64u << 20);
/// As valueRange, nullopt for a volume without any finite value (all NaN or +-inf).
std::optional<std::pair<double, double>> finiteRange(const VolumeSource& source, std::size_t maxSlabBytes = 64u << 20);

/// Writes a volume slab by slab (memory does not grow with its size).
/// Output appears at its name only after commit(): written as pipeline::AtomicFile temporaries
/// and renamed, so a failure or a signal leaves nothing behind.
class VolumeWriter {
public:
    virtual ~VolumeWriter() = default;
    /// Writes z-slices [z0, z0 + nz); values x fastest, converted to the volume's dtype
    /// (integers: rounded and saturated). Slabs may come in any order, each exactly once.
    virtual void writeSlab(std::int64_t z0, std::int64_t nz, std::span<const float> values) = 0;
    /// Replaces the value range commit() stores (info.valueRange), for writers that learn it
    /// while writing (`voxstream make`). Values are in stored units (u8: 0..255).
    /// @throw vx::InputError when lo > hi or either is not finite.
    virtual void setValueRange(std::pair<double, double> range) = 0;
    /// Stores attributes (spacing, origin, value range) and moves the file into place.
    virtual void commit() = 0;
};

/// How createVolume treats an HDF5 file that exists.
enum class ExistingFile : std::uint8_t {
    Refuse,  ///< unless it holds nothing but the dataset being written (a run done again)
    Replace, ///< the whole file is replaced (`make --overwrite`), whatever else it held
};

/// "file.h5:/name" -> chunked HDF5 dataset (chunk min(64, dim) per axis), in a new file that
/// replaces file.h5 when committed (HDF5 files hold other objects: see ExistingFile);
/// anything else -> raw little-endian file plus "<file>.json" sidecar.
/// info.dims, dtype, spacing, origin and valueRange are written.
/// @throw vx::InputError for an unusable target (bad spec, unwritable folder, an existing
///        HDF5 file with other objects under ExistingFile::Refuse).
std::unique_ptr<VolumeWriter> createVolume(std::string_view spec, const VolumeInfo& info,
                                           ExistingFile existing = ExistingFile::Refuse);

} // namespace vx::storage
