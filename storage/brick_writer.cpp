// writeBrickStore (brick_store.hpp): streams any volume source into the brick store, out of
// core, through super-blocks of chunks.
//
// The pyramid is an octree of chunks: level-k chunk p has the level-(k-1) chunks 2p + {0,1}^3
// as children (C is even, so each parent voxel's 2x2x2 children lie in one child chunk). A
// super-block is the subtree of 2^m x 2^m x 2^m level-0 chunks under one level-m chunk: its
// level-0 chunks are read, compressed and written in parallel, each box-filtered into the
// super-block's level-1 region as it goes; then levels 1..m follow from those regions. Above
// m, one parent chunk per level accumulates its children depth-first. Memory is therefore the
// regions of one super-block, one parent chunk per level above it, and one working set per
// thread (a token pool), whatever the input size; m comes from options.memoryBytes.
//
// Statistics need the one-voxel apron on the high side of each chunk, which lives in the
// neighbour chunks, possibly in a super-block written much later. Each chunk therefore keeps
// the min/max of 8 parts of itself (all of it, its low x/y/z faces, their edges and its first
// voxel); /stats/K is assembled from those at the end, exactly.
//
// Error tiers (STYLE.md habit 4): bad options and targets are vx::InputError, thrown before
// anything is created; HDF5 and I/O failures are vx::Error naming the target; signals end the
// write with BrickStoreInterrupted. Every exit but success removes the temporaries.
#include "storage/brick_store.hpp"

#include <fcntl.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <unistd.h>
// For ZSTD_estimateCCtxSize_usingCParams (sizing the memory budget; exported by libzstd 1.5).
#define ZSTD_STATIC_LINKING_ONLY
#include <zstd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <filesystem>
#include <limits>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "pipeline/error.hpp"
#include "storage/codec.hpp"
#include "storage/dtype.hpp"
#include "storage/float_range.hpp"
#include "storage/hdf5_util.hpp"
#include "storage/progress.hpp"
#include "storage/volume_detail.hpp"
#include "storage/volume_spec.hpp"
#include "storage/xdmf.hpp"

namespace vx::storage {

namespace fs = std::filesystem;

BrickStoreInterrupted::BrickStoreInterrupted(int signal)
    : Error(std::string("interrupted by ") + (signal == SIGTERM  ? "SIGTERM"
                                              : signal == SIGINT ? "SIGINT"
                                                                 : "a signal")),
      m_signal(signal)
{
}

namespace {

constexpr int kMinChunk = 8;
constexpr int kMaxChunk = 1024;
/// Largest super-block: 8^3 = 512 level-0 chunks keep two to a hundred cores busy; more only
/// grows the regions.
constexpr int kMaxSuperLevel = 3;
constexpr std::uint64_t kMaxInputCacheBytes = 256ull << 20;

using Clock = std::chrono::steady_clock;

// ---- signals: a flag the chunk loop checks (the handler does nothing else: async-signal-safe) ----

std::atomic<int> g_signal{0};
static_assert(std::atomic<int>::is_always_lock_free, "the signal flag must be lock-free");

extern "C" void onStopSignal(int sig)
{
    g_signal.store(sig, std::memory_order_relaxed);
}

/// Installs the SIGINT/SIGTERM handlers for one write and restores the previous ones. A signal
/// that was ignored (nohup, a background job) stays ignored.
class SignalGuard {
public:
    SignalGuard()
    {
        g_signal.store(0);
        struct sigaction sa {};
        sa.sa_handler = onStopSignal;
        sigemptyset(&sa.sa_mask);
        // SA_RESTART: reads and writes in flight complete; the flag is seen at the next chunk.
        sa.sa_flags = SA_RESTART;
        for (std::size_t i = 0; i < kSignals.size(); ++i) {
            struct sigaction old {};
            // sigaction fails only for an invalid signal number; these are valid.
            sigaction(kSignals[i], nullptr, &old);
            m_saved[i] = old;
            if (old.sa_handler != SIG_IGN) {
                sigaction(kSignals[i], &sa, nullptr);
            }
        }
    }
    SignalGuard(const SignalGuard&) = delete;
    SignalGuard& operator=(const SignalGuard&) = delete;
    ~SignalGuard()
    {
        for (std::size_t i = 0; i < kSignals.size(); ++i) {
            sigaction(kSignals[i], &m_saved[i], nullptr);
        }
    }

private:
    static constexpr std::array<int, 2> kSignals{SIGINT, SIGTERM};
    std::array<struct sigaction, 2> m_saved{};
};

void checkInterrupted()
{
    if (const int sig = g_signal.load(std::memory_order_relaxed); sig != 0) {
        throw BrickStoreInterrupted(sig);
    }
}

// ---- geometry helpers ----

std::int64_t ceilDiv(std::int64_t a, std::int64_t b)
{
    return (a + b - 1) / b;
}

std::int64_t product(const Index3& v)
{
    return v[0] * v[1] * v[2];
}

Index3 chunkGrid(const Index3& dims, int chunk)
{
    return {ceilDiv(dims[0], chunk), ceilDiv(dims[1], chunk), ceilDiv(dims[2], chunk)};
}

/// Voxels of chunk c: [c * C, c * C + count) with count clamped at the level's edge.
Index3 chunkCount(const Index3& c, const Index3& dims, int chunk)
{
    Index3 n;
    for (int a = 0; a < 3; ++a) {
        n[a] = std::min<std::int64_t>(chunk, dims[a] - c[a] * chunk);
    }
    return n;
}

/// Chunks of a cube of side 2^s chunks starting at `base`, in Morton (Z-curve) order, those
/// outside the grid n left out: neighbours in space stay neighbours in time, which keeps the
/// input's chunk cache warm.
std::vector<Index3> mortonChunks(const Index3& base, int s, const Index3& n)
{
    std::vector<Index3> out;
    const std::uint64_t count = std::uint64_t(1) << (3 * s);
    for (std::uint64_t t = 0; t < count; ++t) {
        Index3 c = base;
        for (int bit = 0; bit < s; ++bit) {
            c[0] += static_cast<std::int64_t>((t >> (3 * bit)) & 1u) << bit;
            c[1] += static_cast<std::int64_t>((t >> (3 * bit + 1)) & 1u) << bit;
            c[2] += static_cast<std::int64_t>((t >> (3 * bit + 2)) & 1u) << bit;
        }
        if (c[0] < n[0] && c[1] < n[1] && c[2] < n[2]) {
            out.push_back(c);
        }
    }
    return out;
}

/// A box of float voxels of one level held in memory: voxel v (level coordinates) sits at
/// data[((v.z - lo.z) * dims.y + (v.y - lo.y)) * dims.x + (v.x - lo.x)].
struct View {
    float* data = nullptr;
    Index3 lo{0, 0, 0};
    Index3 dims{0, 0, 0};

    float* row(std::int64_t y, std::int64_t z) const { return data + ((z - lo[2]) * dims[1] + (y - lo[1])) * dims[0]; }
};

// ---- per-chunk statistics: min/max of 8 parts, combined with the neighbours' at the end ----

/// part[mask]: the voxels whose local coordinate is 0 on every axis in mask (bit 0: x, 1: y,
/// 2: z); part[0] is the whole chunk. A chunk's apron on the high side is exactly the parts
/// `mask` of its neighbours at offset `mask`.
struct Summary {
    std::array<float, 8> lo;
    std::array<float, 8> hi;

    Summary()
    {
        lo.fill(std::numeric_limits<float>::infinity());
        hi.fill(-std::numeric_limits<float>::infinity());
    }
};
static_assert(sizeof(Summary) == 64);

struct MinMax {
    float lo = std::numeric_limits<float>::infinity();
    float hi = -std::numeric_limits<float>::infinity();
};

template <bool kCheckFinite> void accumulate(MinMax& m, const float* v, std::size_t n)
{
    // kCheckFinite: NaN and +-inf are skipped; else NaN fails the comparisons, infinities count.
    const auto [lo, hi] = floatRange<kCheckFinite>(v, n);
    m.lo = std::min(m.lo, lo);
    m.hi = std::max(m.hi, hi);
}

template <bool kCheckFinite> Summary summarizeT(const float* v, const Index3& n)
{
    const auto at = [&](std::int64_t x, std::int64_t y, std::int64_t z) { return v + (z * n[1] + y) * n[0] + x; };
    std::array<MinMax, 8> part;
    accumulate<kCheckFinite>(part[0], v, static_cast<std::size_t>(product(n)));
    for (std::int64_t z = 0; z < n[2]; ++z) {
        for (std::int64_t y = 0; y < n[1]; ++y) {
            accumulate<kCheckFinite>(part[1], at(0, y, z), 1); // x = 0 face
        }
        accumulate<kCheckFinite>(part[2], at(0, 0, z), static_cast<std::size_t>(n[0])); // y = 0 face
        accumulate<kCheckFinite>(part[3], at(0, 0, z), 1);                              // x = y = 0 edge
    }
    for (std::int64_t y = 0; y < n[1]; ++y) {
        accumulate<kCheckFinite>(part[4], at(0, y, 0), static_cast<std::size_t>(n[0])); // z = 0 face
        accumulate<kCheckFinite>(part[5], at(0, y, 0), 1);                              // x = z = 0 edge
    }
    accumulate<kCheckFinite>(part[6], at(0, 0, 0), static_cast<std::size_t>(n[0])); // y = z = 0 edge
    accumulate<kCheckFinite>(part[7], at(0, 0, 0), 1);
    Summary s;
    for (std::size_t i = 0; i < 8; ++i) {
        s.lo[i] = part[i].lo;
        s.hi[i] = part[i].hi;
    }
    return s;
}

bool isIntegral(DType t)
{
    return t != DType::F32 && t != DType::F64;
}

Summary summarize(DType t, const float* v, const Index3& n)
{
    return isIntegral(t) ? summarizeT<false>(v, n) : summarizeT<true>(v, n);
}

// ---- the 2x box filter ----

/// The value level K + 1 stores for the mean of its children: integers round half away from
/// zero and saturate (as convertFromFloat), floats round to float32 (the working precision).
template <class T> float storedMean(double mean)
{
    if constexpr (std::is_floating_point_v<T>) {
        return static_cast<float>(mean);
    } else {
        constexpr double lo = static_cast<double>(std::numeric_limits<T>::lowest());
        constexpr double hi = static_cast<double>(std::numeric_limits<T>::max());
        return static_cast<float>(std::clamp(std::round(mean), lo, hi));
    }
}

/// Writes the parents of a chunk's voxels (box [lo, lo + n) of level K, lo even) into dst
/// (level K + 1): parent i averages the children 2i, 2i + 1 that exist, so an odd edge voxel
/// averages itself alone. Children are summed in double in a fixed order: deterministic bits.
template <class T> void downsampleT(const float* src, const Index3& lo, const Index3& n, const View& dst)
{
    const Index3 plo{lo[0] / 2, lo[1] / 2, lo[2] / 2};
    const Index3 pn{(n[0] + 1) / 2, (n[1] + 1) / 2, (n[2] + 1) / 2};
    const std::int64_t fullX = n[0] / 2;
    for (std::int64_t pz = 0; pz < pn[2]; ++pz) {
        const std::int64_t nz = std::min<std::int64_t>(2, n[2] - 2 * pz);
        for (std::int64_t py = 0; py < pn[1]; ++py) {
            const std::int64_t ny = std::min<std::int64_t>(2, n[1] - 2 * py);
            std::array<const float*, 4> rows{};
            int nrows = 0;
            for (std::int64_t dz = 0; dz < nz; ++dz) {
                for (std::int64_t dy = 0; dy < ny; ++dy) {
                    rows[static_cast<std::size_t>(nrows++)] = src + ((2 * pz + dz) * n[1] + (2 * py + dy)) * n[0];
                }
            }
            float* out = dst.row(plo[1] + py, plo[2] + pz) + (plo[0] - dst.lo[0]);
            if (nrows == 4) {
                for (std::int64_t px = 0; px < fullX; ++px) {
                    const std::int64_t x = 2 * px;
                    const double s = (static_cast<double>(rows[0][x]) + rows[0][x + 1]) +
                                     (static_cast<double>(rows[1][x]) + rows[1][x + 1]) +
                                     (static_cast<double>(rows[2][x]) + rows[2][x + 1]) +
                                     (static_cast<double>(rows[3][x]) + rows[3][x + 1]);
                    out[px] = storedMean<T>(s * 0.125);
                }
            } else {
                for (std::int64_t px = 0; px < fullX; ++px) {
                    const std::int64_t x = 2 * px;
                    double s = 0;
                    for (int r = 0; r < nrows; ++r) {
                        s += static_cast<double>(rows[static_cast<std::size_t>(r)][x]) +
                             rows[static_cast<std::size_t>(r)][x + 1];
                    }
                    out[px] = storedMean<T>(s / (2.0 * nrows));
                }
            }
            if (n[0] % 2 != 0) { // the odd last column
                const std::int64_t x = n[0] - 1;
                double s = 0;
                for (int r = 0; r < nrows; ++r) {
                    s += rows[static_cast<std::size_t>(r)][x];
                }
                out[fullX] = storedMean<T>(s / nrows);
            }
        }
    }
}

void downsample(DType t, const float* src, const Index3& lo, const Index3& n, const View& dst)
{
    switch (t) {
    case DType::U8:
        return downsampleT<std::uint8_t>(src, lo, n, dst);
    case DType::I8:
        return downsampleT<std::int8_t>(src, lo, n, dst);
    case DType::U16:
        return downsampleT<std::uint16_t>(src, lo, n, dst);
    case DType::I16:
        return downsampleT<std::int16_t>(src, lo, n, dst);
    case DType::U32:
        return downsampleT<std::uint32_t>(src, lo, n, dst);
    case DType::I32:
        return downsampleT<std::int32_t>(src, lo, n, dst);
    case DType::F32:
    case DType::F64:
        return downsampleT<float>(src, lo, n, dst);
    }
}

// ---- HDF5 pieces the shared wrappers do not cover ----

/// "File too large" out of HDF5's "... errno = 27, error message = 'File too large' ..."; empty
/// when the message carries no errno (then the HDF5 text itself is the best explanation).
std::string ioReason(const std::string& hdf5Message)
{
    const std::size_t at = hdf5Message.find("errno = ");
    if (at == std::string::npos) {
        return {};
    }
    const int code = std::atoi(hdf5Message.c_str() + at + 8);
    return code > 0 ? std::string(std::strerror(code)) : std::string();
}

/// The one-line error for a failed write: "<target>: cannot write: No space left on device".
[[noreturn]] void throwWriteError(const fs::path& target, const std::string& what, const std::string& hdf5Message)
{
    const std::string reason = ioReason(hdf5Message);
    throw Error(target.string() + ": cannot write" + (what.empty() ? "" : " " + what) + ": " +
                (reason.empty() ? hdf5Message : reason));
}

/// Checks an HDF5 result with the Lock held; failures become throwWriteError.
template <class T> T checkedWrite(T result, const char* call, const fs::path& target, const std::string& what)
{
    if (result < 0) {
        std::string stack = h5::errorStackMessage();
        if (stack.empty()) {
            stack = std::string(call) + " failed";
        }
        throwWriteError(target, what, stack);
    }
    return result;
}

/// The output file: closed quietly on error paths (the temporary is being removed anyway,
/// and a failing flush must not add lines to the one-line error), checked on success.
class OutputFile {
public:
    OutputFile() = default;
    OutputFile(const OutputFile&) = delete;
    OutputFile& operator=(const OutputFile&) = delete;
    ~OutputFile() { closeQuietly(); }

    void create(const fs::path& path, const fs::path& target)
    {
        h5::Lock lock;
        const h5::Id fapl(checkedWrite(H5Pcreate(H5P_FILE_ACCESS), "H5Pcreate", target, ""));
        // The 1.10 format: fixed-size chunked datasets get a fixed-array chunk index (O(1)
        // lookups for the renderer's direct chunk reads). Readers need HDF5 >= 1.10.
        checkedWrite(H5Pset_libver_bounds(fapl.get(), H5F_LIBVER_V110, H5F_LIBVER_V110), "H5Pset_libver_bounds", target,
                     "");
        m_id = checkedWrite(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl.get()), "H5Fcreate", target, "");
    }
    hid_t get() const noexcept { return m_id; }
    /// Flushes and closes: write errors (disk full) surface here.
    void close(const fs::path& target)
    {
        h5::Lock lock;
        const hid_t id = std::exchange(m_id, H5I_INVALID_HID);
        checkedWrite(H5Fclose(id), "H5Fclose", target, "");
    }
    void closeQuietly() noexcept
    {
        if (m_id < 0) {
            return;
        }
        try {
            h5::Lock lock;
            H5Fclose(std::exchange(m_id, H5I_INVALID_HID)); // result unchecked: see the class comment
            H5Eclear2(H5E_DEFAULT);
        } catch (...) {
            m_id = H5I_INVALID_HID;
        }
    }

private:
    hid_t m_id = H5I_INVALID_HID;
};

/// "512 bytes", "1.5 KiB", "32.0 MiB", "2.0 GiB".
std::string sizeText(std::uint64_t bytes)
{
    char buf[32];
    const double b = static_cast<double>(bytes);
    if (bytes < 1024) {
        std::snprintf(buf, sizeof buf, "%llu bytes", static_cast<unsigned long long>(bytes));
    } else if (bytes < (1u << 20)) {
        std::snprintf(buf, sizeof buf, "%.1f KiB", b / 1024);
    } else if (bytes < (1ull << 30)) {
        std::snprintf(buf, sizeof buf, "%.1f MiB", b / (1 << 20));
    } else {
        std::snprintf(buf, sizeof buf, "%.1f GiB", b / (1 << 30));
    }
    return buf;
}

/// Stops the write before the system refuses it (the file-size limit, a full disk), keeping
/// room for what HDF5 still writes when it closes the file.
///
/// Why not let the write fail: HDF5 before 1.14.1 frees a file whose H5Fclose fails to flush
/// but keeps its id, and its atexit handler then crashes on that id (HDFGroup/hdf5#2291).
/// A write error from the system also leaves dirty metadata no API can discard, so the close
/// would fail. Checked before every chunk, the failure is ours and the close still succeeds.
/// Free space is checked too, best effort: another writer may take it meanwhile.
class WriteRoom {
public:
    WriteRoom(const fs::path& target, std::uint64_t reserve) : m_reserve(reserve)
    {
        m_folder = target.parent_path().empty() ? fs::path(".") : target.parent_path();
        struct rlimit rl {};
        if (::getrlimit(RLIMIT_FSIZE, &rl) == 0 && rl.rlim_cur != RLIM_INFINITY) {
            m_fileLimit = static_cast<std::uint64_t>(rl.rlim_cur);
        }
    }

    /// With the Lock held, before `bytes` more go into the file (file < 0: before it exists).
    void check(hid_t file, std::uint64_t bytes, const fs::path& target, const std::string& what) const
    {
        hsize_t size = 0;
        if (file >= 0 && H5Fget_filesize(file, &size) < 0) {
            H5Eclear2(H5E_DEFAULT);
            return; // no size, no check: the write itself will report a failure
        }
        const std::uint64_t after = static_cast<std::uint64_t>(size) + bytes + m_reserve;
        const std::string where = target.string() + ": cannot write" + (what.empty() ? "" : " " + what) + ": ";
        if (after > m_fileLimit) {
            throw Error(where + std::strerror(EFBIG) + " (the file size limit is " + sizeText(m_fileLimit) +
                        ", the store needs more)");
        }
        struct statvfs fsStat {};
        if (::statvfs(m_folder.c_str(), &fsStat) == 0) {
            const std::uint64_t free = static_cast<std::uint64_t>(fsStat.f_bavail) * fsStat.f_frsize;
            if (bytes + m_reserve > free) {
                throw Error(where + std::strerror(ENOSPC) + " (" + sizeText(free) + " free in " + m_folder.string() +
                            ")");
            }
        }
    }

private:
    fs::path m_folder;
    std::uint64_t m_fileLimit = std::numeric_limits<std::uint64_t>::max();
    std::uint64_t m_reserve;
};

void writeChunk(hid_t file, hid_t dset, const Index3& lo, std::span<const std::byte> bytes, const WriteRoom& room,
                const fs::path& target, const std::string& level)
{
    const hsize_t offset[3] = {static_cast<hsize_t>(lo[2]), static_cast<hsize_t>(lo[1]), static_cast<hsize_t>(lo[0])};
    h5::Lock lock;
    room.check(file, bytes.size(), target, level);
    // Filter mask 0: every filter of the pipeline (shuffle, zstd) was applied, by us.
    checkedWrite(H5Dwrite_chunk(dset, H5P_DEFAULT, 0, offset, bytes.size(), bytes.data()), "H5Dwrite_chunk", target,
                 level);
}

void writeIntAttribute(hid_t obj, const char* name, long long value, const fs::path& target)
{
    h5::Lock lock;
    h5::Id space(checkedWrite(H5Screate(H5S_SCALAR), "H5Screate", target, name));
    h5::Id attr(checkedWrite(H5Acreate2(obj, name, H5T_STD_I64LE, space.get(), H5P_DEFAULT, H5P_DEFAULT), "H5Acreate2",
                             target, name));
    checkedWrite(H5Awrite(attr.get(), H5T_NATIVE_LLONG, &value), "H5Awrite", target, name);
}

/// A variable-length UTF-8 string attribute (h5py reads it as str).
void writeStringAttribute(hid_t obj, const char* name, const std::string& value, const fs::path& target)
{
    h5::Lock lock;
    h5::Id space(checkedWrite(H5Screate(H5S_SCALAR), "H5Screate", target, name));
    h5::Id type(checkedWrite(H5Tcopy(H5T_C_S1), "H5Tcopy", target, name));
    checkedWrite(H5Tset_size(type.get(), H5T_VARIABLE), "H5Tset_size", target, name);
    checkedWrite(H5Tset_cset(type.get(), H5T_CSET_UTF8), "H5Tset_cset", target, name);
    h5::Id attr(checkedWrite(H5Acreate2(obj, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), "H5Acreate2",
                             target, name));
    const char* text = value.c_str();
    checkedWrite(H5Awrite(attr.get(), type.get(), &text), "H5Awrite", target, name);
}

/// A string attribute of either kind (fixed or variable length); nullopt when absent or not a
/// string. @throw vx::Error when HDF5 fails on an attribute that exists.
std::optional<std::string> readStringAttribute(hid_t obj, const char* name)
{
    if (!h5::attributeExists(obj, name, name)) {
        return std::nullopt;
    }
    h5::Id attr = h5::attributeOpen(obj, name, name);
    h5::Id type = h5::attributeType(attr.get(), name);
    if (h5::typeClass(type.get(), name) != H5T_STRING) {
        return std::nullopt;
    }
    h5::Lock lock;
    if (H5Tis_variable_str(type.get()) > 0) {
        h5::Id mem(H5Tcopy(H5T_C_S1));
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

// ---- temporaries ----

/// Removes ".<name>.tmp-<pid>" files beside target left by runs that no longer exist (killed
/// with SIGKILL, power loss). A pid that is alive, or not ours to signal, is left alone.
void removeStaleTemporaries(const fs::path& target)
{
    const fs::path folder = target.parent_path().empty() ? fs::path(".") : target.parent_path();
    // Appended piecewise: GCC 12 at -O3 warns falsely (-Wrestrict) on "." + std::string&&.
    std::string prefix = ".";
    prefix += target.filename().string();
    prefix += ".tmp-";
    std::error_code ec;
    for (const fs::directory_entry& entry : fs::directory_iterator(folder, ec)) {
        const std::string name = entry.path().filename().string();
        if (name.size() <= prefix.size() || name.compare(0, prefix.size(), prefix) != 0) {
            continue;
        }
        const std::string digits = name.substr(prefix.size());
        if (digits.find_first_not_of("0123456789") != std::string::npos || digits.size() > 9) {
            continue;
        }
        const long pid = std::stol(digits);
        if (pid <= 0 || pid == static_cast<long>(::getpid())) {
            continue;
        }
        if (::kill(static_cast<pid_t>(pid), 0) != 0 && errno == ESRCH) {
            std::error_code rm;
            fs::remove(entry.path(), rm); // best effort: another run may be removing it too
        }
    }
}

/// Removes the temporaries unless committed; after a failed rename also what was moved.
class Temporaries {
public:
    explicit Temporaries(std::vector<fs::path> paths) : m_paths(std::move(paths)) {}
    Temporaries(const Temporaries&) = delete;
    Temporaries& operator=(const Temporaries&) = delete;
    ~Temporaries()
    {
        if (m_committed) {
            return;
        }
        for (const fs::path& p : m_paths) {
            std::error_code ec;
            fs::remove(p, ec); // best effort: nothing else to do about a failure here
        }
    }
    void commit() noexcept { m_committed = true; }
    void also(fs::path p) { m_paths.push_back(std::move(p)); }

private:
    std::vector<fs::path> m_paths;
    bool m_committed = false;
};

std::optional<std::pair<dev_t, ino_t>> fileIdentity(const fs::path& p)
{
    struct stat st {};
    if (::stat(p.c_str(), &st) != 0) {
        return std::nullopt;
    }
    return std::pair{st.st_dev, st.st_ino};
}

/// fsync on a file by name (the HDF5 library does not sync), so the rename that follows
/// publishes data that is on the disk.
void syncFile(const fs::path& p, const fs::path& target)
{
    const int fd = ::open(p.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) {
        throw Error(target.string() + ": cannot reopen " + p.string() + " to sync: " + std::strerror(errno));
    }
    const int rc = ::fsync(fd);
    const int saved = errno;
    ::close(fd);
    if (rc != 0 && saved != EINVAL && saved != EROFS) {
        throw Error(target.string() + ": cannot write: " + std::strerror(saved));
    }
}

// ---- working sets: tokens that are the buffers (STYLE.md habit 7) ----

struct Work {
    std::vector<float> data;         ///< one chunk as float32 (level 0: read from the input)
    std::vector<std::byte> encoded;  ///< the chunk in the stored dtype, padded to the chunk shape
    std::vector<std::byte> shuffled; ///< after the byte shuffle (when on)
    std::vector<std::byte> compressed;
};

class WorkPool {
public:
    explicit WorkPool(std::size_t n) : m_all(n)
    {
        for (Work& w : m_all) {
            m_free.push_back(&w);
        }
    }

    class Lease {
    public:
        Lease(WorkPool& pool, Work* w) : m_pool(pool), m_work(w) {}
        Lease(const Lease&) = delete;
        Lease& operator=(const Lease&) = delete;
        ~Lease() { m_pool.release(m_work); }
        Work& operator*() const noexcept { return *m_work; }

    private:
        WorkPool& m_pool;
        Work* m_work;
    };

    /// Waits for a free working set. The arena runs at most size() tasks at once and nested
    /// parallelism is isolated, so in practice this never waits.
    Lease acquire()
    {
        std::unique_lock lock(m_mutex);
        m_cv.wait(lock, [&] { return !m_free.empty(); });
        Work* w = m_free.back();
        m_free.pop_back();
        return Lease(*this, w);
    }

private:
    void release(Work* w) noexcept
    {
        {
            std::lock_guard lock(m_mutex);
            m_free.push_back(w);
        }
        m_cv.notify_one();
    }

    std::vector<Work> m_all;
    std::vector<Work*> m_free;
    std::mutex m_mutex;
    std::condition_variable m_cv;
};

// ---- validation ----

void checkOptions(const BrickStoreOptions& o)
{
    if (o.chunk < kMinChunk || o.chunk > kMaxChunk) {
        throw InputError("--chunk " + std::to_string(o.chunk) + " is out of range " + std::to_string(kMinChunk) + ".." +
                         std::to_string(kMaxChunk));
    }
    if (o.chunk % 2 != 0) {
        throw InputError("--chunk " + std::to_string(o.chunk) +
                         " must be even (each coarser voxel's 2x2x2 children must lie in one chunk)");
    }
    if (o.levels == 0 || o.levels < -1) {
        throw InputError("--levels " + std::to_string(o.levels) + " must be >= 1 (or auto)");
    }
    if (o.zstdLevel < 1 || o.zstdLevel > 22) {
        throw InputError("--zstd " + std::to_string(o.zstdLevel) + " is out of range 1..22");
    }
}

std::string lowerExtension(const fs::path& p)
{
    std::string ext = p.extension().string();
    for (char& c : ext) {
        c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    }
    return ext;
}

void checkTarget(const VolumeSource& input, const fs::path& target)
{
    const std::string name = target.string();
    if (name.empty()) {
        throw InputError("no output file named");
    }
    if (name.find(":/") != std::string::npos) {
        throw InputError(name + ": the store is a whole file; name it without ':/dataset' (e.g. store.h5)");
    }
    const std::string ext = lowerExtension(target);
    if (ext != ".h5" && ext != ".hdf5") {
        throw InputError(name + ": the store must be named .h5 or .hdf5");
    }
    detail::checkWritableFolder(target);
    const std::string inputName = input.info().name;
    if (!inputName.empty()) {
        const std::string inputFile = splitVolumeSpec(inputName).file;
        const auto in = fileIdentity(inputFile);
        const auto out = fileIdentity(target);
        if (in && out && *in == *out) {
            throw InputError(name + ": is the input file (" + inputName + "); write the store elsewhere");
        }
    }
}

// ---------------------------------------------------------------------------------------------

struct Level {
    LevelGeometry geo;
    Index3 grid{0, 0, 0};      ///< chunks per axis
    Index3 chunkDims{0, 0, 0}; ///< the HDF5 chunk shape: min(C, dims) per axis
    std::size_t chunkBytes = 0;
    std::string name; ///< "/levels/K", for messages
    h5::Id dset;
    std::vector<Summary> summaries;

    std::size_t index(const Index3& c) const
    {
        return static_cast<std::size_t>((c[2] * grid[1] + c[1]) * grid[0] + c[0]);
    }
};

class BrickWriter {
public:
    BrickWriter(const VolumeSource& input, const fs::path& target, const BrickStoreOptions& options);
    BrickStoreReport run();

private:
    void plan();
    void createDatasets();
    void node(int k, const Index3& p);
    void superblock(const Index3& b);
    /// Summaries, encoding, compression and the chunk write of level-k chunk c (values n).
    void emit(int k, const Index3& c, const float* data, const Index3& n, Work& w);
    void writeStats();
    void writeAttributes();
    void commit();

    /// Runs body(i) for i in [0, n) on the writer's threads, nested parallelism isolated.
    template <class F> void parallel(std::size_t n, F&& body)
    {
        m_arena->execute([&] {
            tbb::parallel_for(std::size_t(0), n,
                              [&](std::size_t i) { tbb::this_task_arena::isolate([&] { body(i); }); });
        });
    }

    const VolumeSource& m_input;
    const VolumeInfo& m_info;
    BrickStoreOptions m_options;
    fs::path m_target;
    fs::path m_xdmfTarget;
    fs::path m_temp;
    fs::path m_xdmfTemp;
    DType m_dtype;
    std::size_t m_esize;
    int m_chunk;

    // Declared before the HDF5 objects (m_levels holds the datasets), so destroyed after them:
    // datasets close, then the file, then the temporaries are removed.
    Temporaries m_temporaries;
    OutputFile m_file;

    std::vector<Level> m_levels;
    int m_top = 0;   ///< L: the last level
    int m_super = 0; ///< m: super-blocks are the subtrees of level-m chunks
    std::size_t m_threads = 1;

    std::vector<std::vector<float>> m_regions; ///< [j]: level j of the current super-block, j = 1..min(m, L)
    std::vector<std::vector<float>> m_parents; ///< [k]: the level-k chunk being assembled, k = m+1..L
    std::unique_ptr<WorkPool> m_pool;
    std::unique_ptr<tbb::task_arena> m_arena;
    std::unique_ptr<ProgressBar> m_progress;
    std::unique_ptr<WriteRoom> m_room;

    std::atomic<std::int64_t> m_chunksWritten{0};
    std::atomic<std::uint64_t> m_bytesIn{0};
    std::atomic<std::uint64_t> m_bytesOut{0};
    std::vector<std::pair<double, double>> m_levelRanges;
};

BrickWriter::BrickWriter(const VolumeSource& input, const fs::path& target, const BrickStoreOptions& options)
    : m_input(input), m_info(input.info()), m_options(options), m_target(target),
      m_xdmfTarget(fs::path(target).replace_extension(".xdmf")), m_temp(detail::temporaryPath(target)),
      m_xdmfTemp(detail::temporaryPath(m_xdmfTarget)), m_dtype(m_info.dtype), m_esize(dtypeSize(m_info.dtype)),
      m_chunk(options.chunk), m_temporaries({m_temp, m_xdmfTemp})
{
    LevelGeometry g0{m_info.dims, m_info.spacing, m_info.origin};
    const int maxLevels = options.levels < 0 ? 64 : options.levels - 1;
    for (const LevelGeometry& g : levelPyramid(g0, m_chunk, maxLevels)) {
        Level level;
        level.geo = g;
        level.grid = chunkGrid(g.dims, m_chunk);
        for (int a = 0; a < 3; ++a) {
            level.chunkDims[a] = std::min<std::int64_t>(m_chunk, g.dims[a]);
        }
        level.chunkBytes = static_cast<std::size_t>(product(level.chunkDims)) * m_esize;
        level.name = "/levels/" + std::to_string(m_levels.size());
        m_levels.push_back(std::move(level));
    }
    m_top = static_cast<int>(m_levels.size()) - 1;
    plan();
}

void BrickWriter::plan()
{
    const std::uint64_t memory = m_options.memoryBytes;
    const Level& l0 = m_levels[0];
    const std::uint64_t chunkVoxels = static_cast<std::uint64_t>(product(l0.chunkDims));
    const std::uint64_t chunkBytes = l0.chunkBytes;

    // One working set: the float chunk, its encoding (and shuffle), the compressed bound, a
    // zstd context, and what the input needs per read in flight.
    const ZSTD_compressionParameters cp = ZSTD_getCParams(m_options.zstdLevel, chunkBytes, 0);
    std::uint64_t perWork = chunkVoxels * sizeof(float) + chunkBytes + (m_options.shuffle ? chunkBytes : 0) +
                            ZSTD_compressBound(chunkBytes) + ZSTD_estimateCCtxSize_usingCParams(cp);
    if (m_info.chunk) {
        const std::uint64_t inChunk = static_cast<std::uint64_t>(product(*m_info.chunk)) * m_esize;
        perWork += 2 * inChunk; // a decoded chunk and its raw bytes
    } else {
        perWork += std::min<std::uint64_t>(8ull << 20, 8 * chunkBytes); // a raw reader's staging
    }

    std::uint64_t chunksAll = 0;
    for (const Level& l : m_levels) {
        chunksAll += static_cast<std::uint64_t>(product(l.grid));
    }
    const std::uint64_t base =
        chunksAll * sizeof(Summary) + (m_info.chunk ? brickInputCacheBytes(m_info, m_options) : 0) + (1u << 20);

    const auto regionsBytes = [&](int m) {
        std::uint64_t bytes = 0;
        for (int j = 1; j <= std::min(m, m_top); ++j) {
            std::uint64_t v = 1;
            for (int a = 0; a < 3; ++a) {
                v *= static_cast<std::uint64_t>(
                    std::min<std::int64_t>((std::int64_t(1) << (m - j)) * m_chunk, m_levels[j].geo.dims[a]));
            }
            bytes += v * sizeof(float);
        }
        for (int k = m + 1; k <= m_top; ++k) {
            bytes += static_cast<std::uint64_t>(product(m_levels[k].chunkDims)) * sizeof(float);
        }
        return bytes;
    };

    const std::size_t hw = static_cast<std::size_t>(std::max(1, tbb::this_task_arena::max_concurrency()));
    // No super-block larger than the whole volume: the regions would only be clamped.
    int mCap = 0;
    while (mCap < kMaxSuperLevel) {
        const std::int64_t side = std::int64_t(1) << mCap;
        if (side >= l0.grid[0] && side >= l0.grid[1] && side >= l0.grid[2]) {
            break;
        }
        ++mCap;
    }
    for (int m = mCap; m >= 0; --m) {
        const std::uint64_t fixed = base + regionsBytes(m);
        const std::size_t wanted = std::min<std::size_t>(hw, std::size_t(1) << (3 * m));
        if (fixed + wanted * perWork <= memory || (m == 0 && fixed + perWork <= memory)) {
            m_super = m;
            m_threads = static_cast<std::size_t>(std::clamp<std::uint64_t>((memory - fixed) / perWork, 1, hw));
            return;
        }
    }
    const std::uint64_t need = base + regionsBytes(0) + perWork;
    throw InputError("--memory " + sizeText(memory) + " is too small for --chunk " + std::to_string(m_chunk) + " " +
                     std::string(dtypeName(m_dtype)) + " chunks of this volume (" + dimsText(m_info.dims) +
                     "): need at least " + sizeText(need));
}

void BrickWriter::createDatasets()
{
    const std::string ctx = m_target.string();
    h5::Id lcpl = h5::plistCreate(H5P_LINK_CREATE, ctx);
    h5::plistSetCreateIntermediateGroup(lcpl.get(), true, ctx);
    // The writer never goes through HDF5's chunk cache (direct chunk writes): keep none.
    h5::Id dapl = h5::plistCreate(H5P_DATASET_ACCESS, ctx);
    h5::plistSetChunkCache(dapl.get(), 521, 0, 1.0, ctx);
    const unsigned zstdLevel = static_cast<unsigned>(m_options.zstdLevel);
    for (Level& level : m_levels) {
        const Index3& d = level.geo.dims;
        h5::Id space = h5::spaceCreateSimple(
            {static_cast<hsize_t>(d[2]), static_cast<hsize_t>(d[1]), static_cast<hsize_t>(d[0])}, ctx);
        h5::Id dcpl = h5::plistCreate(H5P_DATASET_CREATE, ctx);
        h5::plistSetChunk(dcpl.get(),
                          {static_cast<hsize_t>(level.chunkDims[2]), static_cast<hsize_t>(level.chunkDims[1]),
                           static_cast<hsize_t>(level.chunkDims[0])},
                          ctx);
        {
            h5::Lock lock;
            if (m_options.shuffle) {
                checkedWrite(H5Pset_shuffle(dcpl.get()), "H5Pset_shuffle", m_target, level.name);
            }
            // Optional: HDF5 accepts the pipeline without a zstd filter registered in this
            // process; we apply it ourselves and write the chunks directly.
            checkedWrite(H5Pset_filter(dcpl.get(), kFilterZstd, H5Z_FLAG_OPTIONAL, 1, &zstdLevel), "H5Pset_filter",
                         m_target, level.name);
        }
        level.dset = h5::datasetCreate(m_file.get(), level.name, h5::fileType(m_dtype), space.get(), lcpl.get(), dcpl.get(),
                                       dapl.get(), ctx + ":" + level.name);
        level.summaries.assign(static_cast<std::size_t>(product(level.grid)), Summary{});
    }
}

BrickStoreReport BrickWriter::run()
{
    const auto start = Clock::now();
    removeStaleTemporaries(m_target);
    removeStaleTemporaries(m_xdmfTarget);

    // Memory is taken up front, all of it: the regions and parents at their largest, the
    // working sets as they first fill (then reused, so the allocator never churns).
    const int top = std::min(m_super, m_top);
    m_regions.resize(static_cast<std::size_t>(m_top) + 1);
    for (int j = 1; j <= top; ++j) {
        std::uint64_t v = 1;
        for (int a = 0; a < 3; ++a) {
            v *= static_cast<std::uint64_t>(
                std::min<std::int64_t>((std::int64_t(1) << (m_super - j)) * m_chunk, m_levels[j].geo.dims[a]));
        }
        m_regions[static_cast<std::size_t>(j)].resize(v);
    }
    m_parents.resize(static_cast<std::size_t>(m_top) + 1);
    for (int k = m_super + 1; k <= m_top; ++k) {
        m_parents[static_cast<std::size_t>(k)].resize(static_cast<std::size_t>(product(m_levels[k].chunkDims)));
    }
    m_pool = std::make_unique<WorkPool>(m_threads);
    m_arena = std::make_unique<tbb::task_arena>(static_cast<int>(m_threads));

    // Room kept for what follows the last chunk: the chunk index (a few dozen bytes a chunk),
    // /stats (16 bytes a chunk), object headers and attributes.
    std::uint64_t chunksAll = 0;
    for (const Level& l : m_levels) {
        chunksAll += static_cast<std::uint64_t>(product(l.grid));
    }
    m_room = std::make_unique<WriteRoom>(m_target, (1u << 20) + 64 * chunksAll);
    m_room->check(H5I_INVALID_HID, 0, m_target, "");
    m_file.create(m_temp, m_target);
    createDatasets();

    const std::uint64_t inputBytes = static_cast<std::uint64_t>(m_info.voxelCount()) * m_esize;
    m_progress = std::make_unique<ProgressBar>("brick", inputBytes, m_options.progress);

    if (m_super >= m_top) {
        // Every super-block holds whole level-L chunks: they are independent.
        const Index3& g0 = m_levels[0].grid;
        const std::int64_t side = std::int64_t(1) << m_super;
        const Index3 nb{ceilDiv(g0[0], side), ceilDiv(g0[1], side), ceilDiv(g0[2], side)};
        for (std::int64_t z = 0; z < nb[2]; ++z) {
            for (std::int64_t y = 0; y < nb[1]; ++y) {
                for (std::int64_t x = 0; x < nb[0]; ++x) {
                    superblock({x, y, z});
                }
            }
        }
    } else {
        const Index3& gt = m_levels[static_cast<std::size_t>(m_top)].grid;
        for (std::int64_t z = 0; z < gt[2]; ++z) {
            for (std::int64_t y = 0; y < gt[1]; ++y) {
                for (std::int64_t x = 0; x < gt[0]; ++x) {
                    node(m_top, {x, y, z});
                }
            }
        }
    }
    checkInterrupted();
    writeStats();
    writeAttributes();
    commit();
    m_progress->finish();

    BrickStoreReport report;
    report.levels = static_cast<int>(m_levels.size());
    report.chunks = m_chunksWritten.load();
    report.bytesIn = m_bytesIn.load();
    report.bytesOut = m_bytesOut.load();
    report.seconds = std::chrono::duration<double>(Clock::now() - start).count();
    return report;
}

void BrickWriter::node(int k, const Index3& p)
{
    // Children at level k - 1, in Morton order; each downsamples itself into m_parents[k].
    const Level& below = m_levels[static_cast<std::size_t>(k - 1)];
    for (const Index3& q : mortonChunks({2 * p[0], 2 * p[1], 2 * p[2]}, 1, below.grid)) {
        if (k - 1 == m_super) {
            superblock(q);
        } else {
            node(k - 1, q);
        }
    }
    const Level& level = m_levels[static_cast<std::size_t>(k)];
    const Index3 n = chunkCount(p, level.geo.dims, m_chunk);
    const float* data = m_parents[static_cast<std::size_t>(k)].data();
    WorkPool::Lease lease = m_pool->acquire();
    emit(k, p, data, n, *lease);
    if (k < m_top) {
        const Level& above = m_levels[static_cast<std::size_t>(k + 1)];
        const Index3 pp{p[0] / 2, p[1] / 2, p[2] / 2};
        const View dst{m_parents[static_cast<std::size_t>(k + 1)].data(),
                       {pp[0] * m_chunk, pp[1] * m_chunk, pp[2] * m_chunk},
                       chunkCount(pp, above.geo.dims, m_chunk)};
        downsample(m_dtype, data, {p[0] * m_chunk, p[1] * m_chunk, p[2] * m_chunk}, n, dst);
    }
}

void BrickWriter::superblock(const Index3& b)
{
    const int top = std::min(m_super, m_top);
    // The view of level j's region for this super-block.
    const auto region = [&](int j) {
        const std::int64_t side = (std::int64_t(1) << (m_super - j)) * m_chunk;
        const Index3 lo{b[0] * side, b[1] * side, b[2] * side};
        const Index3& d = m_levels[static_cast<std::size_t>(j)].geo.dims;
        return View{m_regions[static_cast<std::size_t>(j)].data(),
                    lo,
                    {std::min(side, d[0] - lo[0]), std::min(side, d[1] - lo[1]), std::min(side, d[2] - lo[2])}};
    };
    for (int j = 0; j <= top; ++j) {
        const Level& level = m_levels[static_cast<std::size_t>(j)];
        const int s = m_super - j;
        const std::int64_t side = std::int64_t(1) << s;
        const std::vector<Index3> chunks = mortonChunks({b[0] * side, b[1] * side, b[2] * side}, s, level.grid);
        const std::optional<View> src = j >= 1 ? std::optional<View>(region(j)) : std::nullopt;
        std::optional<View> dst;
        if (j < top) {
            dst = region(j + 1);
        } else if (j < m_top) {
            // The super-block's own level-m chunk: into its parent, assembled above.
            const Index3 pp{b[0] / 2, b[1] / 2, b[2] / 2};
            dst = View{m_parents[static_cast<std::size_t>(j + 1)].data(),
                       {pp[0] * m_chunk, pp[1] * m_chunk, pp[2] * m_chunk},
                       chunkCount(pp, m_levels[static_cast<std::size_t>(j + 1)].geo.dims, m_chunk)};
        }
        parallel(chunks.size(), [&](std::size_t i) {
            checkInterrupted();
            const Index3& c = chunks[i];
            const Index3 lo{c[0] * m_chunk, c[1] * m_chunk, c[2] * m_chunk};
            const Index3 n = chunkCount(c, level.geo.dims, m_chunk);
            const std::size_t voxels = static_cast<std::size_t>(product(n));
            WorkPool::Lease lease = m_pool->acquire();
            Work& w = *lease;
            if (w.data.size() < voxels) {
                w.data.resize(voxels);
            }
            if (j == 0) {
                m_input.read(lo, n, std::span<float>(w.data.data(), voxels));
            } else {
                for (std::int64_t z = 0; z < n[2]; ++z) {
                    for (std::int64_t y = 0; y < n[1]; ++y) {
                        const float* row = src->row(lo[1] + y, lo[2] + z) + (lo[0] - src->lo[0]);
                        std::copy(row, row + n[0], w.data.data() + (z * n[1] + y) * n[0]);
                    }
                }
            }
            emit(j, c, w.data.data(), n, w);
            if (dst) {
                downsample(m_dtype, w.data.data(), lo, n, *dst);
            }
            if (j == 0) {
                m_progress->add(voxels * m_esize);
            }
        });
    }
}

void BrickWriter::emit(int k, const Index3& c, const float* data, const Index3& n, Work& w)
{
    Level& level = m_levels[static_cast<std::size_t>(k)];
    level.summaries[level.index(c)] = summarize(m_dtype, data, n);

    // Encode into the full chunk shape: HDF5 stores edge chunks whole, padded with the fill
    // value (0).
    const Index3& pc = level.chunkDims;
    w.encoded.resize(level.chunkBytes);
    const std::size_t voxels = static_cast<std::size_t>(product(n));
    if (n == pc) {
        convertFromFloat(m_dtype, std::span<const float>(data, voxels), w.encoded);
    } else {
        std::fill(w.encoded.begin(), w.encoded.end(), std::byte{0});
        const std::size_t rowBytes = static_cast<std::size_t>(n[0]) * m_esize;
        for (std::int64_t z = 0; z < n[2]; ++z) {
            for (std::int64_t y = 0; y < n[1]; ++y) {
                const std::size_t at = static_cast<std::size_t>((z * pc[1] + y) * pc[0]) * m_esize;
                convertFromFloat(m_dtype, std::span<const float>(data + (z * n[1] + y) * n[0], std::size_t(n[0])),
                                 std::span<std::byte>(w.encoded.data() + at, rowBytes));
            }
        }
    }
    std::span<const std::byte> plain = w.encoded;
    if (m_options.shuffle && m_esize > 1) {
        w.shuffled.resize(w.encoded.size());
        shuffleBytes(w.encoded, m_esize, w.shuffled);
        plain = w.shuffled;
    }
    zstdCompress(plain, m_options.zstdLevel, w.compressed);
    checkInterrupted();
    writeChunk(m_file.get(), level.dset.get(), {c[0] * m_chunk, c[1] * m_chunk, c[2] * m_chunk}, w.compressed, *m_room,
               m_target, level.name);
    m_chunksWritten.fetch_add(1, std::memory_order_relaxed);
    m_bytesIn.fetch_add(level.chunkBytes, std::memory_order_relaxed);
    m_bytesOut.fetch_add(w.compressed.size(), std::memory_order_relaxed);
}

void BrickWriter::writeStats()
{
    const std::string ctx = m_target.string();
    m_levelRanges.clear();
    for (std::size_t k = 0; k < m_levels.size(); ++k) {
        checkInterrupted();
        const Level& level = m_levels[k];
        const Index3& g = level.grid;
        const std::string name = "/stats/" + std::to_string(k);
        h5::Id lcpl = h5::plistCreate(H5P_LINK_CREATE, ctx);
        h5::plistSetCreateIntermediateGroup(lcpl.get(), true, ctx);
        const std::vector<hsize_t> dims{static_cast<hsize_t>(g[2]), static_cast<hsize_t>(g[1]),
                                        static_cast<hsize_t>(g[0]), 2};
        h5::Id space = h5::spaceCreateSimple(dims, ctx);
        h5::Id dset = h5::datasetCreate(m_file.get(), name, H5T_IEEE_F64LE, space.get(), lcpl.get(), H5P_DEFAULT,
                                        H5P_DEFAULT, ctx + ":" + name);
        // One layer of chunks at a time: memory stays at one layer however many chunks.
        std::vector<double> layer(static_cast<std::size_t>(g[0] * g[1] * 2));
        MinMax range;
        for (std::int64_t cz = 0; cz < g[2]; ++cz) {
            for (std::int64_t cy = 0; cy < g[1]; ++cy) {
                for (std::int64_t cx = 0; cx < g[0]; ++cx) {
                    const Index3 c{cx, cy, cz};
                    const Summary& own = level.summaries[level.index(c)];
                    float lo = own.lo[0];
                    float hi = own.hi[0];
                    range.lo = std::min(range.lo, own.lo[0]);
                    range.hi = std::max(range.hi, own.hi[0]);
                    for (unsigned mask = 1; mask < 8; ++mask) {
                        const Index3 q{cx + (mask & 1u), cy + ((mask >> 1) & 1u), cz + ((mask >> 2) & 1u)};
                        if (q[0] >= g[0] || q[1] >= g[1] || q[2] >= g[2]) {
                            continue;
                        }
                        const Summary& s = level.summaries[level.index(q)];
                        lo = std::min(lo, s.lo[mask]);
                        hi = std::max(hi, s.hi[mask]);
                    }
                    const std::size_t at = static_cast<std::size_t>(cy * g[0] + cx) * 2;
                    layer[at] = lo;
                    layer[at + 1] = hi;
                }
            }
            h5::Id fileSpace = h5::datasetSpace(dset.get(), ctx);
            const std::vector<hsize_t> count{1, static_cast<hsize_t>(g[1]), static_cast<hsize_t>(g[0]), 2};
            h5::spaceSelectHyperslab(fileSpace.get(), {static_cast<hsize_t>(cz), 0, 0, 0}, count, ctx);
            h5::Id memSpace = h5::spaceCreateSimple(count, ctx);
            h5::datasetWrite(dset.get(), H5T_NATIVE_DOUBLE, memSpace.get(), fileSpace.get(), layer.data(),
                             ctx + ":" + name);
        }
        dset.close(ctx + ":" + name);
        // A level without finite values stores [0, 0], as valueRange() reports one.
        m_levelRanges.push_back(range.lo <= range.hi ? std::pair<double, double>{range.lo, range.hi}
                                                     : std::pair<double, double>{0.0, 0.0});
    }
}

void BrickWriter::writeAttributes()
{
    const std::string ctx = m_target.string();
    for (std::size_t k = 0; k < m_levels.size(); ++k) {
        Level& level = m_levels[k];
        const LevelGeometry& g = level.geo;
        const std::string lctx = ctx + ":" + level.name;
        h5::attributeWriteDoubles(level.dset.get(), "spacing", {g.spacing[0], g.spacing[1], g.spacing[2]}, lctx);
        h5::attributeWriteDoubles(level.dset.get(), "origin", {g.origin[0], g.origin[1], g.origin[2]}, lctx);
        h5::attributeWriteDoubles(level.dset.get(), "value_range", {m_levelRanges[k].first, m_levelRanges[k].second},
                                  lctx);
        writeIntAttribute(level.dset.get(), "level", static_cast<long long>(k), m_target);
        level.dset.close(lctx);
    }
    const hid_t root = m_file.get();
    const LevelGeometry& g0 = m_levels[0].geo;
    writeStringAttribute(root, "format", kStoreFormatName, m_target);
    writeIntAttribute(root, "format_version", kStoreFormatVersion, m_target);
    writeIntAttribute(root, "chunk", m_chunk, m_target);
    writeIntAttribute(root, "levels", static_cast<long long>(m_levels.size()), m_target);
    h5::attributeWriteDoubles(root, "spacing", {g0.spacing[0], g0.spacing[1], g0.spacing[2]}, ctx);
    h5::attributeWriteDoubles(root, "origin", {g0.origin[0], g0.origin[1], g0.origin[2]}, ctx);
    h5::attributeWriteDoubles(root, "value_range", {m_levelRanges[0].first, m_levelRanges[0].second}, ctx);
    writeStringAttribute(root, "source", m_info.name, m_target);
}

void BrickWriter::commit()
{
    checkInterrupted();
    m_file.close(m_target);
    syncFile(m_temp, m_target);

    std::vector<LevelGeometry> geometry;
    for (const Level& l : m_levels) {
        geometry.push_back(l.geo);
    }
    // The attribute is named after the input's dataset ("density" for f.h5:/density).
    std::string attribute = "value";
    const VolumeSpec spec = splitVolumeSpec(m_info.name);
    if (spec.isHdf5()) {
        attribute = spec.dataset.substr(spec.dataset.find_last_of('/') + 1);
    }
    writeTextFile(m_xdmfTemp, brickStoreXdmf(m_target.filename().string(), attribute, m_dtype, geometry));
    checkInterrupted();

    // The sidecar first, the store last: a store at the target is always complete, with its
    // sidecar beside it.
    std::error_code ec;
    fs::rename(m_xdmfTemp, m_xdmfTarget, ec);
    if (ec) {
        throw Error(m_xdmfTarget.string() + ": cannot move " + m_xdmfTemp.string() + " into place: " + ec.message());
    }
    m_temporaries.also(m_xdmfTarget);
    fs::rename(m_temp, m_target, ec);
    if (ec) {
        throw Error(m_target.string() + ": cannot move " + m_temp.string() + " into place: " + ec.message());
    }
    m_temporaries.commit();
}

} // namespace

std::vector<LevelGeometry> levelPyramid(const LevelGeometry& level0, int chunk, int maxLevels)
{
    VX_CHECK(chunk >= 1);
    std::vector<LevelGeometry> levels{level0};
    const auto fits = [&](const LevelGeometry& g) {
        return g.dims[0] <= chunk && g.dims[1] <= chunk && g.dims[2] <= chunk;
    };
    while (static_cast<int>(levels.size()) <= std::max(maxLevels, 0) && !fits(levels.back())) {
        const LevelGeometry& f = levels.back();
        LevelGeometry c;
        for (int a = 0; a < 3; ++a) {
            c.dims[a] = (f.dims[a] + 1) / 2;
            c.spacing[a] = 2 * f.spacing[a];
            c.origin[a] = f.origin[a] + 0.5 * f.spacing[a];
        }
        levels.push_back(c);
    }
    return levels;
}

std::uint64_t brickInputCacheBytes(const VolumeInfo& info, const BrickStoreOptions& options) noexcept
{
    if (!info.chunk) {
        return 0;
    }
    const Index3& in = *info.chunk;
    const std::uint64_t inBytes = static_cast<std::uint64_t>(product(in)) * dtypeSize(info.dtype);
    // Input chunks that tile ours are each read by exactly one of our chunks: a cache would
    // only hold dead chunks (and fault in fresh pages for each). Keep room for the few in flight.
    const bool tiles = options.chunk > 0 && std::all_of(in.begin(), in.end(), [&](std::int64_t c) {
                           return c > 0 && options.chunk % c == 0;
                       });
    if (tiles) {
        return std::min<std::uint64_t>(options.memoryBytes / 8, 2 * inBytes);
    }
    // Otherwise neighbours of ours share input chunks; level-0 chunks are read in Morton order
    // within a super-block, so a quarter of the budget keeps most of them until reused.
    return std::min<std::uint64_t>(options.memoryBytes / 4, kMaxInputCacheBytes);
}

BrickStoreReport writeBrickStore(const VolumeSource& input, const std::string& output, const BrickStoreOptions& options)
{
    checkOptions(options);
    const fs::path target(output);
    checkTarget(input, target);
    const SignalGuard signals; // before the temporary exists, restored after it is gone
    try {
        BrickWriter writer(input, target, options);
        return writer.run();
    } catch (const InputError&) {
        throw;
    } catch (const Error& e) {
        // The writer is gone, and with it the temporaries. A signal explains any failure that
        // followed it; a write that failed for a system reason says just that reason.
        if (const int sig = g_signal.load(); sig != 0) {
            throw BrickStoreInterrupted(sig);
        }
        const std::string message = e.what();
        const std::string reason = ioReason(message);
        if (!reason.empty() && message.compare(0, target.string().size(), target.string()) == 0 &&
            message.find(": cannot write") == std::string::npos) {
            throw Error(target.string() + ": cannot write: " + reason);
        }
        throw;
    }
}

bool isBrickStore(const std::string& path) noexcept
{
    try {
        if (!fs::is_regular_file(path) || !h5::fileIsHdf5(path)) {
            return false;
        }
        h5::Id file = h5::fileOpenReadOnly(path);
        const std::optional<std::string> format = readStringAttribute(file.get(), "format");
        return format && *format == kStoreFormatName;
    } catch (...) {
        return false;
    }
}

} // namespace vx::storage
