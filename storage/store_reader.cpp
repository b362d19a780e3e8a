#include "storage/store_reader.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <tuple>
#include <utility>

#include "pipeline/error.hpp"
#include "storage/dtype.hpp"
#include "storage/float_range.hpp"
#include "storage/hdf5_util.hpp"

namespace vx::storage {
namespace {

double readScalarAttribute(hid_t obj, const std::string& attr, const std::string& context)
{
    if (!h5::attributeExists(obj, attr, context)) throw InputError(context + ": not a brick store (no '" + attr + "' attribute)");
    h5::Id a = h5::attributeOpen(obj, attr, context);
    h5::Id type = h5::attributeType(a.get(), context);
    const H5T_class_t cls = h5::typeClass(type.get(), context);
    if (cls != H5T_INTEGER && cls != H5T_FLOAT) throw InputError(context + ": attribute '" + attr + "' is not a number");
    h5::Id space = h5::attributeSpace(a.get(), context);
    // A scalar or a one-element array: anything else (null, empty, several values) is not one number.
    std::uint64_t n = h5::spaceClass(space.get(), context) == H5S_NULL ? 0 : 1;
    for (hsize_t d : h5::spaceDims(space.get(), context)) n = d == 1 ? n : 0;
    if (n != 1) throw InputError(context + ": attribute '" + attr + "' should hold one number");
    double v = 0;
    h5::attributeRead(a.get(), H5T_NATIVE_DOUBLE, &v, context);
    return v;
}

/// The largest float <= v, and the smallest float >= v (v not NaN). A double outside float's
/// range converts to an infinity here; a plain float(v) would be undefined behaviour.
float floatBelow(double v)
{
    constexpr double kMax = std::numeric_limits<float>::max();
    if (v > kMax) return std::numeric_limits<float>::max();
    if (v < -kMax) return -std::numeric_limits<float>::infinity();
    const float f = float(v);
    return double(f) > v ? std::nextafter(f, -std::numeric_limits<float>::infinity()) : f;
}

float floatAbove(double v) { return -floatBelow(-v); }

/// A store level whose reads are checked against its statistics: the finite values of a box
/// must lie inside the union of the ranges of the chunks it overlaps (each covers its voxels and
/// the one-voxel apron on its high side, so a voxel's own chunk alone covers it). Statistics
/// narrower than the data would let empty-space skipping drop visible voxels; where a read
/// shows that, the store is refused instead of rendered wrong.
class StatsCheckedLevel final : public VolumeSource {
public:
    StatsCheckedLevel(std::unique_ptr<VolumeSource> level, std::vector<float> stats, const Index3& grid,
                      std::string context)
        : m_level(std::move(level)), m_info(m_level->info()), m_stats(std::move(stats)), m_grid(grid),
          m_context(std::move(context))
    {
        m_info.format = "brick store";
        VX_CHECK(m_level->info().chunk.has_value());
        VX_CHECK(m_stats.size() == std::size_t(grid[0] * grid[1] * grid[2]) * 2);
        // Where the level decodes its own chunks, each is checked once, as decoded, against
        // its own statistics (which cover its voxels), rather than each read box afterwards.
        m_perChunk = m_level->setChunkCheck(
            [this](const Index3& ci, DType dtype, std::span<const std::byte> values) { checkChunk(ci, dtype, values); });
    }

    const VolumeInfo& info() const noexcept override { return m_info; }
    IoCounters ioCounters() const override { return m_level->ioCounters(); }
    const UnwrittenChunks* unwrittenChunks() const noexcept override { return m_level->unwrittenChunks(); }
    void setCacheCapacity(std::size_t bytes) override { m_level->setCacheCapacity(bytes); }
    std::size_t cacheCapacity() const noexcept override { return m_level->cacheCapacity(); }
    void prefetch(const Index3& lo, const Index3& count) const override { m_level->prefetch(lo, count); }

    void readStrided(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                     BlockSink* sink) const override
    {
        if (m_perChunk) m_level->readStrided(lo, count, dst, strideY, strideZ, sink); // checked as decoded
        else VolumeSource::readStrided(lo, count, dst, strideY, strideZ, sink);       // through read(): checked there
    }

    void read(const Index3& lo, const Index3& count, std::span<float> dst) const override
    {
        m_level->read(lo, count, dst);
        if (dst.empty() || m_perChunk) return;
        const Index3& C = *m_level->info().chunk;
        Index3 c0, c1;
        for (std::size_t a = 0; a < 3; ++a) {
            c0[a] = lo[a] / C[a];
            c1[a] = std::min((lo[a] + count[a] - 1) / C[a], m_grid[a] - 1);
        }
        float allowedLo = std::numeric_limits<float>::infinity();
        float allowedHi = -allowedLo;
        for (std::int64_t z = c0[2]; z <= c1[2]; ++z)
            for (std::int64_t y = c0[1]; y <= c1[1]; ++y)
                for (std::int64_t x = c0[0]; x <= c1[0]; ++x) {
                    const std::size_t i = std::size_t((z * m_grid[1] + y) * m_grid[0] + x) * 2;
                    allowedLo = std::min(allowedLo, m_stats[i]);
                    allowedHi = std::max(allowedHi, m_stats[i + 1]);
                }
        // One pass that vectorizes (NaN drops out of both comparisons); infinities, which the
        // statistics leave out, are filtered only when that pass finds something outside.
        auto [vlo, vhi] = floatRange<false>(dst.data(), dst.size());
        if (vlo >= allowedLo && vhi <= allowedHi) return;
        std::tie(vlo, vhi) = floatRange<true>(dst.data(), dst.size());
        if (vlo > vhi || (vlo >= allowedLo && vhi <= allowedHi)) return;
        throw InputError(m_context + ": statistics disagree with the data: voxels (" + std::to_string(lo[0]) + ", " +
                         std::to_string(lo[1]) + ", " + std::to_string(lo[2]) + ") + " + dimsText(count) +
                         " hold values in [" + numberText(vlo) + ", " + numberText(vhi) + "], the statistics of their chunks say [" +
                         numberText(allowedLo) + ", " + numberText(allowedHi) + "]");
    }

private:
    /// The finite values of chunk ci's voxels inside the volume must lie in its statistics.
    void checkChunk(const Index3& ci, DType dtype, std::span<const std::byte> values) const
    {
        const VolumeInfo& info = m_level->info();
        const Index3& C = *info.chunk;
        Index3 n;
        for (std::size_t a = 0; a < 3; ++a) n[a] = std::min(C[a], info.dims[a] - ci[a] * C[a]);
        const std::size_t elem = dtypeSize(dtype);
        VX_CHECK(values.size() == std::size_t(C[0] * C[1] * C[2]) * elem && n[0] > 0 && n[1] > 0 && n[2] > 0);
        const std::size_t at = std::size_t((ci[2] * m_grid[1] + ci[1]) * m_grid[0] + ci[0]) * 2;
        const float allowedLo = m_stats[at], allowedHi = m_stats[at + 1];
        // As read() below: one pass that vectorizes (NaN drops out of both comparisons),
        // infinities filtered only if it finds something outside. Float chunks are scanned in
        // place (whole when inside the volume); other types through a row of floats.
        float vlo = std::numeric_limits<float>::infinity(), vhi = -vlo;
        bool finiteOnly = false;
        const auto scan = [&](const float* v, std::size_t count) {
            const auto [lo, hi] = finiteOnly ? floatRange<true>(v, count) : floatRange<false>(v, count);
            vlo = std::min(vlo, lo);
            vhi = std::max(vhi, hi);
        };
        thread_local std::vector<float> row;
        const bool inPlace = dtype == DType::F32 && std::uintptr_t(values.data()) % alignof(float) == 0;
        const auto pass = [&] {
            if (inPlace && n == C) {
                scan(reinterpret_cast<const float*>(values.data()), values.size() / sizeof(float));
                return;
            }
            row.resize(std::size_t(n[0]));
            for (std::int64_t z = 0; z < n[2]; ++z)
                for (std::int64_t y = 0; y < n[1]; ++y) {
                    const std::span<const std::byte> bytes = values.subspan(std::size_t((z * C[1] + y) * C[0]) * elem, std::size_t(n[0]) * elem);
                    if (inPlace) {
                        scan(reinterpret_cast<const float*>(bytes.data()), std::size_t(n[0]));
                    } else {
                        convertToFloat(dtype, bytes, row);
                        scan(row.data(), row.size());
                    }
                }
        };
        pass();
        if (vlo >= allowedLo && vhi <= allowedHi) return;
        vlo = std::numeric_limits<float>::infinity(), vhi = -vlo;
        finiteOnly = true;
        pass();
        if (vlo > vhi || (vlo >= allowedLo && vhi <= allowedHi)) return;
        throw InputError(m_context + ": statistics disagree with the data: the chunk at voxel (" + std::to_string(ci[0] * C[0]) +
                         ", " + std::to_string(ci[1] * C[1]) + ", " + std::to_string(ci[2] * C[2]) + ") holds values in [" +
                         numberText(vlo) + ", " + numberText(vhi) + "], its statistics say [" + numberText(allowedLo) + ", " +
                         numberText(allowedHi) + "]");
    }

    std::unique_ptr<VolumeSource> m_level;
    VolumeInfo m_info; ///< the level's, as a store's
    std::vector<float> m_stats; ///< a copy: OpenedStore::stats is the renderer's to use
    Index3 m_grid;
    std::string m_context;
    bool m_perChunk = false; ///< the level checks each chunk it decodes (checkChunk), not each read
};

} // namespace

namespace {
std::unique_ptr<OpenedStore> openStoreChecked(const std::string& path, const OpenOptions& options);
} // namespace

namespace store_checks {

Root checkRoot(double formatVersion, double chunk, double levels, const std::string& path)
{
    if (formatVersion != kStoreFormatVersion)
        throw InputError(path + ": brick store format version " + std::to_string(formatVersion) + ", this build reads " +
                         std::to_string(kStoreFormatVersion));
    if (!(chunk >= 1 && chunk <= 4096 && chunk == std::floor(chunk)))
        throw InputError(path + ": chunk attribute " + std::to_string(chunk) + " is not a size");
    if (!(levels >= 1 && levels <= 64 && levels == std::floor(levels)))
        throw InputError(path + ": levels attribute " + std::to_string(levels) + " is not a level count");
    return Root{int(chunk), int(levels)};
}

Index3 checkLevel(const std::string& name, int k, const Index3& dims, const std::optional<Index3>& chunk,
                  const Index3* parentDims, int storeChunk)
{
    VX_CHECK(storeChunk >= 1);
    for (std::int64_t d : dims)
        if (d < 1 || d > kMaxVolumeAxis) throw InputError(name + ": level shape " + dimsText(dims) + " is not valid");
    if (parentDims) {
        for (int a = 0; a < 3; ++a)
            if (dims[std::size_t(a)] != ((*parentDims)[std::size_t(a)] + 1) / 2)
                throw InputError(name + ": shape does not halve level " + std::to_string(k - 1));
    }
    if (!chunk) throw InputError(name + ": level is not chunked");
    for (int a = 0; a < 3; ++a) {
        const std::int64_t c = (*chunk)[std::size_t(a)];
        if (c != std::min<std::int64_t>(storeChunk, dims[std::size_t(a)]) && c != storeChunk)
            throw InputError(name + ": chunk shape differs from the store's chunk " + std::to_string(storeChunk));
    }
    Index3 grid;
    std::int64_t chunks = 1;
    for (int a = 0; a < 3; ++a) {
        const std::size_t ua = std::size_t(a);
        grid[ua] = (dims[ua] + (*chunk)[ua] - 1) / (*chunk)[ua]; // dims <= 2^31, chunk >= 1: no overflow
        if (__builtin_mul_overflow(chunks, grid[ua], &chunks) || chunks > kMaxChunksPerLevel)
            throw InputError(name + ": more than 2^24 chunks in one level (" + std::to_string(grid[0]) + " x ... of " +
                             std::to_string(storeChunk) + "^3)");
    }
    return grid;
}

void checkStatsShape(const std::string& context, std::span<const std::uint64_t> shape, const Index3& grid)
{
    if (shape.size() != 4 || shape[0] != std::uint64_t(grid[2]) || shape[1] != std::uint64_t(grid[1]) ||
        shape[2] != std::uint64_t(grid[0]) || shape[3] != 2)
        throw InputError(context + ": shape does not match the level's chunk grid");
}

std::vector<float> statsToFloat(std::span<const double> values, const std::string& context)
{
    if (values.size() % 2 != 0) throw InputError(context + ": odd number of statistics values");
    std::vector<float> stats(values.size());
    constexpr float kInf = std::numeric_limits<float>::infinity();
    for (std::size_t i = 0; i < values.size(); i += 2) {
        const double lo = values[i], hi = values[i + 1];
        if (std::isnan(lo) || std::isnan(hi)) throw InputError(context + ": NaN in statistics");
        const bool none = lo == std::numeric_limits<double>::infinity() && hi == -std::numeric_limits<double>::infinity();
        // lo > hi would skip a chunk whatever its voxels: the statistics cannot be trusted.
        if (lo > hi && !none)
            throw InputError(context + ": chunk " + std::to_string(i / 2) + " has min " + numberText(lo) + " > max " + numberText(hi));
        // Round outward so the float range still brackets the data.
        stats[i] = floatBelow(lo);
        stats[i + 1] = floatAbove(hi);
        if (none) {
            stats[i] = kInf;
            stats[i + 1] = -kInf;
        }
    }
    return stats;
}

void checkStatsRange(const std::string& context, std::span<const double> values,
                     const std::optional<std::pair<double, double>>& levelRange, const std::string& levelName)
{
    if (!levelRange) return; // (a level without value_range: the reads check each chunk)
    double lo = std::numeric_limits<double>::infinity(), hi = -lo;
    for (std::size_t i = 0; i + 1 < values.size(); i += 2) {
        if (values[i] > values[i + 1]) continue; // no finite voxel
        lo = std::min(lo, values[i]);
        hi = std::max(hi, values[i + 1]);
    }
    const auto text = [](double a, double b) { return "[" + numberText(a) + ", " + numberText(b) + "]"; };
    if (lo > hi) {
        if (levelRange->first == 0 && levelRange->second == 0) return;
        throw InputError(context + ": statistics say no chunk holds a finite value, but " + levelName + " has value_range " +
                         text(levelRange->first, levelRange->second));
    }
    if (lo != levelRange->first || hi != levelRange->second)
        throw InputError(context + ": statistics span " + text(lo, hi) + ", but " + levelName + " has value_range " +
                         text(levelRange->first, levelRange->second));
}

void checkLevelGeometry(const std::string& name, const LevelGeometry& level, const LevelGeometry& parent)
{
    const auto near = [](double a, double b) { return std::abs(a - b) <= 1e-9 * std::max(std::abs(a), std::abs(b)) + 1e-300; };
    for (int a = 0; a < 3; ++a) {
        const std::size_t ua = std::size_t(a);
        if (!near(level.spacing[ua], 2 * parent.spacing[ua]))
            throw InputError(name + ": spacing is not twice the finer level's");
        if (!near(level.origin[ua], parent.origin[ua] + 0.5 * parent.spacing[ua]))
            throw InputError(name + ": origin is not the finer level's moved half a finer voxel");
    }
}

} // namespace store_checks

std::unique_ptr<OpenedStore> openStore(const std::string& path, const OpenOptions& options)
{
    try {
        return openStoreChecked(path, options);
    } catch (const Error&) {
        h5::rethrowAsInputError();
    }
}

namespace {

std::unique_ptr<OpenedStore> openStoreChecked(const std::string& path, const OpenOptions& options)
{
    auto store = std::make_unique<OpenedStore>();
    store->path = path;
    int levels = 0;
    {
        if (!isBrickStore(path)) throw InputError(path + ": not a voxstream brick store");
        h5::Id file = h5::fileOpenReadOnly(path);
        h5::Id root = h5::objectOpen(file.get(), "/", path);
        const double version = readScalarAttribute(root.get(), "format_version", path);
        const double chunk = readScalarAttribute(root.get(), "chunk", path);
        const double count = readScalarAttribute(root.get(), "levels", path);
        const store_checks::Root r = store_checks::checkRoot(version, chunk, count, path);
        store->chunk = r.chunk;
        levels = r.levels;
    }
    for (int k = 0; k < levels; ++k) {
        const std::string name = path + ":/levels/" + std::to_string(k);
        auto level = openVolume(name, options);
        const VolumeInfo& info = level->info();
        const Index3 grid = store_checks::checkLevel(name, k, info.dims, info.chunk,
                                                     k > 0 ? &store->geometry.back().dims : nullptr, store->chunk);
        store->geometry.push_back({info.dims, info.spacing, info.origin});
        if (k > 0) store_checks::checkLevelGeometry(name, store->geometry.back(), store->geometry[std::size_t(k - 1)]);
        store->chunkGrid.push_back(grid);

        // Statistics: (ncz, ncy, ncx, 2) float64; kept as float (skipping needs no more).
        const std::string statsName = "/stats/" + std::to_string(k);
        const std::string context = path + ":" + statsName;
        h5::Id file = h5::fileOpenReadOnly(path);
        if (!h5::linkExists(file.get(), "/stats", context)) throw InputError(context + ": missing");
        if (h5::identifierType(h5::objectOpen(file.get(), "/stats", context).get()) != H5I_GROUP)
            throw InputError(path + ":/stats: not a group");
        if (!h5::linkExists(file.get(), statsName, context)) throw InputError(context + ": missing");
        if (h5::identifierType(h5::objectOpen(file.get(), statsName, context).get()) != H5I_DATASET)
            throw InputError(context + ": not a dataset");
        h5::Id dset = h5::datasetOpen(file.get(), statsName, H5P_DEFAULT, context);
        h5::checkVirtualSources(h5::datasetCreatePlist(dset.get(), context).get(), path, statsName, context,
                                options.allowExternalFiles, nullptr);
        h5::Id type = h5::datasetType(dset.get(), context);
        const H5T_class_t cls = h5::typeClass(type.get(), context);
        if (cls != H5T_INTEGER && cls != H5T_FLOAT) throw InputError(context + ": statistics are not numeric");
        h5::Id space = h5::datasetSpace(dset.get(), context);
        const auto dims = h5::spaceDims(space.get(), context);
        const std::vector<std::uint64_t> shape(dims.begin(), dims.end());
        store_checks::checkStatsShape(context, shape, grid);
        std::vector<double> values(std::size_t(grid[0] * grid[1] * grid[2]) * 2); // <= 2^25 values (checkLevel)
        h5::datasetRead(dset.get(), H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, values.data(), context);
        store->stats.push_back(store_checks::statsToFloat(values, context));
        store_checks::checkStatsRange(context, values, info.valueRange, name);
        store->levels.push_back(std::make_unique<StatsCheckedLevel>(std::move(level), store->stats.back(), grid, context));
    }
    return store;
}

} // namespace

} // namespace vx::storage
