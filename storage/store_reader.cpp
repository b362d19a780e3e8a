#include "storage/store_reader.hpp"

#include <cmath>
#include <limits>

#include "pipeline/error.hpp"
#include "storage/hdf5_util.hpp"

namespace vx::storage {
namespace {

double readScalarAttribute(hid_t obj, const std::string& attr, const std::string& context)
{
    if (!h5::attributeExists(obj, attr, context)) throw InputError(context + ": not a brick store (no '" + attr + "' attribute)");
    h5::Id a = h5::attributeOpen(obj, attr, context);
    h5::Id space = h5::attributeSpace(a.get(), context);
    std::size_t n = 1;
    for (hsize_t d : h5::spaceDims(space.get(), context)) n *= std::size_t(d);
    if (n != 1) throw InputError(context + ": attribute '" + attr + "' should hold one number");
    double v = 0;
    h5::attributeRead(a.get(), H5T_NATIVE_DOUBLE, &v, context);
    return v;
}

} // namespace

std::unique_ptr<OpenedStore> openStore(const std::string& path)
{
    auto store = std::make_unique<OpenedStore>();
    store->path = path;
    int levels = 0;
    {
        if (!isBrickStore(path)) throw InputError(path + ": not a voxstream brick store");
        h5::Id file = h5::fileOpenReadOnly(path);
        h5::Id root = h5::objectOpen(file.get(), "/", path);
        const double version = readScalarAttribute(root.get(), "format_version", path);
        if (version != kStoreFormatVersion)
            throw InputError(path + ": brick store format version " + std::to_string(version) + ", this build reads " +
                             std::to_string(kStoreFormatVersion));
        const double chunk = readScalarAttribute(root.get(), "chunk", path);
        const double count = readScalarAttribute(root.get(), "levels", path);
        if (!(chunk >= 1 && chunk <= 4096 && chunk == std::floor(chunk)))
            throw InputError(path + ": chunk attribute " + std::to_string(chunk) + " is not a size");
        if (!(count >= 1 && count <= 64 && count == std::floor(count)))
            throw InputError(path + ": levels attribute " + std::to_string(count) + " is not a level count");
        store->chunk = int(chunk);
        levels = int(count);
    }
    for (int k = 0; k < levels; ++k) {
        const std::string name = path + ":/levels/" + std::to_string(k);
        auto level = openVolume(name);
        const VolumeInfo& info = level->info();
        if (k > 0) {
            const Index3& prev = store->geometry.back().dims;
            for (int a = 0; a < 3; ++a)
                if (info.dims[std::size_t(a)] != (prev[std::size_t(a)] + 1) / 2)
                    throw InputError(name + ": shape does not halve level " + std::to_string(k - 1));
        }
        if (!info.chunk) throw InputError(name + ": level is not chunked");
        for (int a = 0; a < 3; ++a)
            if ((*info.chunk)[std::size_t(a)] != std::min<std::int64_t>(store->chunk, info.dims[std::size_t(a)]) &&
                (*info.chunk)[std::size_t(a)] != store->chunk)
                throw InputError(name + ": chunk shape differs from the store's chunk " + std::to_string(store->chunk));
        store->geometry.push_back({info.dims, info.spacing, info.origin});
        Index3 grid;
        for (int a = 0; a < 3; ++a) grid[std::size_t(a)] = (info.dims[std::size_t(a)] + (*info.chunk)[std::size_t(a)] - 1) / (*info.chunk)[std::size_t(a)];
        store->chunkGrid.push_back(grid);

        // Statistics: (ncz, ncy, ncx, 2) float64; kept as float (skipping needs no more).
        const std::string statsName = "/stats/" + std::to_string(k);
        const std::string context = path + ":" + statsName;
        h5::Id file = h5::fileOpenReadOnly(path);
        if (!h5::linkExists(file.get(), "/stats", context) || !h5::linkExists(file.get(), statsName, context))
            throw InputError(context + ": missing");
        h5::Id dset = h5::datasetOpen(file.get(), statsName, H5P_DEFAULT, context);
        h5::Id space = h5::datasetSpace(dset.get(), context);
        const auto dims = h5::spaceDims(space.get(), context);
        if (dims.size() != 4 || dims[0] != hsize_t(grid[2]) || dims[1] != hsize_t(grid[1]) || dims[2] != hsize_t(grid[0]) || dims[3] != 2)
            throw InputError(context + ": shape does not match the level's chunk grid");
        std::vector<double> values(std::size_t(grid[0] * grid[1] * grid[2]) * 2);
        h5::datasetRead(dset.get(), H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, values.data(), context);
        std::vector<float> stats(values.size());
        for (std::size_t i = 0; i < values.size(); i += 2) {
            // Round outward so the float range still brackets the data.
            const double lo = values[i], hi = values[i + 1];
            if (std::isnan(lo) || std::isnan(hi)) throw InputError(context + ": NaN in statistics");
            stats[i] = std::nextafter(float(lo), -std::numeric_limits<float>::infinity());
            stats[i + 1] = std::nextafter(float(hi), std::numeric_limits<float>::infinity());
            if (std::isinf(lo) && lo > 0) stats[i] = std::numeric_limits<float>::infinity();
            if (std::isinf(hi) && hi < 0) stats[i + 1] = -std::numeric_limits<float>::infinity();
        }
        store->stats.push_back(std::move(stats));
        store->levels.push_back(std::move(level));
    }
    return store;
}

} // namespace vx::storage
