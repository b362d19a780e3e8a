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
// anything is created; HDF5 and I/O failures are vx::Error naming the target. The store and
// its XDMF sidecar are pipeline::AtomicFile temporaries until both are complete: every exit but
// success (a signal included) removes them.
//
// Geometry, statistics and the box filter are in brick_pyramid.cpp; the HDF5 write calls
// (direct chunk writes with room checks, attributes) in hdf5_util.cpp.
#include "storage/brick_store.hpp"

// For ZSTD_estimateCCtxSize_usingCParams (sizing the memory budget; exported by libzstd 1.5).
#define ZSTD_STATIC_LINKING_ONLY
#include <zstd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "pipeline/atomic_file.hpp"
#include "pipeline/error.hpp"
#include "storage/brick_pyramid.hpp"
#include "storage/codec.hpp"
#include "storage/dtype.hpp"
#include "storage/hdf5_util.hpp"
#include "storage/progress.hpp"
#include "storage/volume_spec.hpp"
#include "storage/xdmf.hpp"

namespace vx::storage {

namespace fs = std::filesystem;

namespace {

using namespace brick;

constexpr int kMinChunk = 8;
constexpr int kMaxChunk = 1024;
/// Largest super-block: 8^3 = 512 level-0 chunks keep two to a hundred cores busy; more only
/// grows the regions.
constexpr int kMaxSuperLevel = 3;
constexpr std::uint64_t kMaxInputCacheBytes = 256ull << 20;

using Clock = std::chrono::steady_clock;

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

/// The levels a store of this input gets (BrickWriter builds the same pyramid).
int levelCount(const VolumeInfo& info, const BrickStoreOptions& options)
{
    return int(levelPyramid({info.dims, info.spacing, info.origin}, options.chunk, options.levels < 0 ? 64 : options.levels - 1).size());
}

void checkTarget(const VolumeSource& input, const fs::path& target, const BrickStoreOptions& options)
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
    // The store and its sidecar against the input and every file it reads (a raw file behind
    // a sidecar, a detached NRRD data file, external storage).
    const VolumeInfo& info = input.info();
    std::vector<pipeline::ReadFile> inputs;
    if (!info.name.empty()) inputs.push_back({splitVolumeSpec(info.name).file, ""});
    for (const std::string& f : info.files) inputs.push_back({f, info.name});
    std::vector<std::string> outputs{name};
    for (int k = 0; k < levelCount(info, options); ++k) outputs.push_back(xdmfPathOf(target, k).string());
    pipeline::checkOutputs(inputs, outputs);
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
    void removeStaleLevelFiles() const noexcept;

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
    std::vector<fs::path> m_xdmfTargets; ///< one a level (xdmfPathOf)
    DType m_dtype;
    std::size_t m_esize;
    int m_chunk;

    // Declared before the HDF5 objects (m_levels holds the datasets), so destroyed after them:
    // datasets close, then the file, then the temporaries are removed.
    std::unique_ptr<pipeline::AtomicFile> m_storeFile;
    std::vector<std::unique_ptr<pipeline::AtomicFile>> m_xdmfFiles;
    h5::OutputFile m_file;

    std::vector<Level> m_levels;
    int m_top = 0;   ///< L: the last level
    int m_super = 0; ///< m: super-blocks are the subtrees of level-m chunks
    std::size_t m_threads = 1;

    std::vector<std::vector<float>> m_regions; ///< [j]: level j of the current super-block, j = 1..min(m, L)
    std::vector<std::vector<float>> m_parents; ///< [k]: the level-k chunk being assembled, k = m+1..L
    std::unique_ptr<WorkPool> m_pool;
    std::unique_ptr<tbb::task_arena> m_arena;
    std::unique_ptr<ProgressBar> m_progress;
    std::unique_ptr<h5::WriteRoom> m_room;

    std::atomic<std::int64_t> m_chunksWritten{0};
    std::atomic<std::uint64_t> m_bytesIn{0};
    std::atomic<std::uint64_t> m_bytesOut{0};
    std::vector<std::pair<double, double>> m_levelRanges;
};

BrickWriter::BrickWriter(const VolumeSource& input, const fs::path& target, const BrickStoreOptions& options)
    : m_input(input), m_info(input.info()), m_options(options), m_target(target),
      m_dtype(m_info.dtype), m_esize(dtypeSize(m_info.dtype)),
      m_chunk(options.chunk)
{
    LevelGeometry g0{m_info.dims, options.spacing.value_or(m_info.spacing), options.origin.value_or(m_info.origin)};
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
    for (int k = 0; k <= m_top; ++k) m_xdmfTargets.push_back(xdmfPathOf(target, k));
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
                h5::checkedWrite(H5Pset_shuffle(dcpl.get()), "H5Pset_shuffle", m_target, level.name);
            }
            // Optional: HDF5 accepts the pipeline without a zstd filter registered in this
            // process; we apply it ourselves and write the chunks directly.
            h5::checkedWrite(H5Pset_filter(dcpl.get(), kFilterZstd, H5Z_FLAG_OPTIONAL, 1, &zstdLevel), "H5Pset_filter",
                         m_target, level.name);
        }
        level.dset = h5::datasetCreate(m_file.get(), level.name, h5::fileType(m_dtype), space.get(), lcpl.get(), dcpl.get(),
                                       dapl.get(), ctx + ":" + level.name);
        level.summaries.assign(static_cast<std::size_t>(product(level.grid)), Summary{});
    }
}

void BrickWriter::removeStaleLevelFiles() const noexcept
{
    // An earlier store of more levels under this name left STORE.lodK.xdmf files for levels
    // this one lacks: removed where they are ours (they name this store's /levels/K), so that
    // none points at a level that is not there. Best effort: the store is complete already.
    for (int k = m_top + 1; k < 64; ++k) {
        const fs::path p = xdmfPathOf(m_target, k);
        std::error_code ec;
        if (!fs::is_regular_file(p, ec) || fs::file_size(p, ec) > (64u << 10)) continue;
        std::ifstream in(p);
        const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
        if (isBrickStoreXdmf(text, m_target.filename().string(), k)) fs::remove(p, ec);
    }
}

BrickStoreReport BrickWriter::run()
{
    const auto start = Clock::now();
    // The temporaries first (AtomicFile also removes those that dead runs left here).
    m_storeFile = std::make_unique<pipeline::AtomicFile>(m_target);
    for (const fs::path& x : m_xdmfTargets) m_xdmfFiles.push_back(std::make_unique<pipeline::AtomicFile>(x));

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
    m_room = std::make_unique<h5::WriteRoom>(m_target, (1u << 20) + 64 * chunksAll);
    m_room->check(H5I_INVALID_HID, 0, m_target, "");
    m_file.create(m_storeFile->temporary(), m_target, true);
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
    h5::writeChunk(m_file.get(), level.dset.get(), {c[0] * m_chunk, c[1] * m_chunk, c[2] * m_chunk}, w.compressed, *m_room,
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
                    const Summary& own = level.summaries[level.index({cx, cy, cz})];
                    range.lo = std::min(range.lo, own.lo[0]);
                    range.hi = std::max(range.hi, own.hi[0]);
                    const auto [lo, hi] = chunkStats(level.summaries, g, {cx, cy, cz});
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
        h5::attributeWriteInt(level.dset.get(), "level", static_cast<long long>(k), m_target);
        level.dset.close(lctx);
    }
    const hid_t root = m_file.get();
    const LevelGeometry& g0 = m_levels[0].geo;
    h5::attributeWriteString(root, "format", kStoreFormatName, m_target);
    h5::attributeWriteInt(root, "format_version", kStoreFormatVersion, m_target);
    h5::attributeWriteInt(root, "chunk", m_chunk, m_target);
    h5::attributeWriteInt(root, "levels", static_cast<long long>(m_levels.size()), m_target);
    h5::attributeWriteDoubles(root, "spacing", {g0.spacing[0], g0.spacing[1], g0.spacing[2]}, ctx);
    h5::attributeWriteDoubles(root, "origin", {g0.origin[0], g0.origin[1], g0.origin[2]}, ctx);
    h5::attributeWriteDoubles(root, "value_range", {m_levelRanges[0].first, m_levelRanges[0].second}, ctx);
    h5::attributeWriteString(root, "source", m_info.name, m_target);
}

void BrickWriter::commit()
{
    m_file.close(m_target);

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
    for (std::size_t k = 0; k < m_xdmfFiles.size(); ++k)
        m_xdmfFiles[k]->write(brickStoreXdmf(m_target.filename().string(), attribute, m_dtype, geometry[k], int(k)));

    // The sidecar first, the store last: a store at the target is always complete, with its
    // sidecar beside it.
    std::size_t committed = 0;
    try {
        for (; committed < m_xdmfFiles.size(); ++committed) m_xdmfFiles[committed]->commit();
        m_storeFile->commit();
    } catch (...) {
        std::error_code ec;
        // best effort: a sidecar without its store describes nothing
        for (std::size_t k = 0; k < committed; ++k) fs::remove(m_xdmfTargets[k], ec);
        throw;
    }
    removeStaleLevelFiles();
}

} // namespace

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
    checkTarget(input, target, options);
    try {
        BrickWriter writer(input, target, options);
        return writer.run();
    } catch (const InputError&) {
        throw;
    } catch (const Error& e) {
        // The writer is gone, and with it the temporaries. A write that failed for a system
        // reason says just that reason.
        const std::string message = e.what();
        const std::string reason = h5::ioReason(message);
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
        const std::optional<std::string> format = h5::attributeReadString(file.get(), "format");
        return format && *format == kStoreFormatName;
    } catch (...) {
        return false;
    }
}

} // namespace vx::storage
