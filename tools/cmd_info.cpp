// `voxstream info INPUT`: what a volume is (shape, type, geometry, layout, value range).
#include <array>
#include <cstdint>
#include <iostream>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include <tbb/global_control.h>
#include <tbb/info.h>
#include <tbb/parallel_reduce.h>
#include <tbb/blocked_range.h>
#include <chrono>
#include <cmath>
#include <limits>
#include "pipeline/error.hpp"
#include "stages/render.hpp"
#include "storage/brick_store.hpp"
#include "storage/dtype.hpp"
#include "storage/store_reader.hpp"
#include "storage/volume.hpp"
#include "storage/volume_spec.hpp"
#include "tools/cli.hpp"
#include "tools/cli_values.hpp"

namespace vx::cli {

namespace {

using namespace vx::storage;

struct InfoOptions {
    std::string input;
    std::optional<Index3> dims;
    std::optional<DType> dtype;
    bool json = false;
    bool scan = false;
    bool allowExternalFiles = false;
    std::optional<std::int64_t> timeStep;
    int threads = 0;
    int block = 64;
};

/// main() may hand us the root app (we add "info") or the "info" subcommand itself.
CLI::App* subcommandOf(CLI::App& app, const char* name, const char* description)
{
    return app.get_name() == name ? &app : app.add_subcommand(name, description);
}

/// Shortest text that reads back as the same double; as a float when it is one (values read
/// from f32 volumes print as 0.99999994, not 0.9999999403953552).
std::string number(double v)
{
    const auto f = static_cast<float>(v);
    return static_cast<double>(f) == v ? numberText(f) : numberText(v);
}

std::string triple(const std::array<double, 3>& v)
{
    return number(v[0]) + " " + number(v[1]) + " " + number(v[2]);
}

std::string humanBytes(std::int64_t bytes)
{
    static constexpr const char* kUnits[] = {"KiB", "MiB", "GiB", "TiB", "PiB", "EiB"};
    double v = static_cast<double>(bytes);
    int unit = -1;
    while (v >= 1024.0 && unit < 5) {
        v /= 1024.0;
        ++unit;
    }
    if (unit < 0) {
        return std::to_string(bytes) + " B";
    }
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.1f %s", v, kUnits[unit]);
    return buf;
}

struct Scan {
    double seconds = 0;
    double lo = 0, hi = 0;
    bool anyFinite = false;
    std::int64_t unreadVoxels = 0; ///< in chunks never written: the fill value, not read
    std::int64_t nonFinite = 0;    ///< NaN and +-Inf voxels (f64 beyond float32's range included)
    std::uint64_t storedBytes = 0; ///< of the voxels read, in the stored dtype
    VolumeSource::IoCounters io;
    int threads = 0;
};

/// Reads the whole volume in block^3 boxes, in parallel, as the renderer does: checks every
/// chunk decodes, gives the exact finite range and the read path's speed.
Scan scanVolume(const VolumeSource& source, int threads, int block)
{
    const VolumeInfo& info = source.info();
    std::unique_ptr<tbb::global_control> limit;
    if (threads > 0) limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, std::size_t(threads));
    Index3 grid;
    for (int a = 0; a < 3; ++a) grid[a] = (info.dims[a] + block - 1) / block;
    const std::int64_t blocks = grid[0] * grid[1] * grid[2];
    struct MinMax {
        double lo = std::numeric_limits<double>::infinity(), hi = -std::numeric_limits<double>::infinity();
        std::int64_t unreadVoxels = 0, nonFinite = 0;
    };
    const VolumeSource::IoCounters before = source.ioCounters(); // (valueRange may have read already)
    const auto start = std::chrono::steady_clock::now();
    const MinMax mm = tbb::parallel_reduce(
        tbb::blocked_range<std::int64_t>(0, blocks, 1), MinMax{},
        [&](const tbb::blocked_range<std::int64_t>& r, MinMax m) {
            thread_local std::vector<float> buf; // reused across blocks: no fresh pages per block
            for (std::int64_t b = r.begin(); b != r.end(); ++b) {
                const Index3 c{b % grid[0], (b / grid[0]) % grid[1], b / (grid[0] * grid[1])};
                Index3 lo, count;
                for (int a = 0; a < 3; ++a) {
                    lo[a] = c[a] * block;
                    count[a] = std::min<std::int64_t>(block, info.dims[a] - lo[a]);
                }
                // Chunks never written hold the fill value: known without reading them.
                if (const std::optional<float> v = uniformValue(source, lo, count)) {
                    if (std::isfinite(*v)) m.lo = std::min(m.lo, double(*v)), m.hi = std::max(m.hi, double(*v));
                    else m.nonFinite += count[0] * count[1] * count[2];
                    m.unreadVoxels += count[0] * count[1] * count[2];
                    continue;
                }
                buf.resize(std::size_t(count[0] * count[1] * count[2]));
                source.read(lo, count, buf);
                // Comparisons that NaN and +-Inf fail, in float: the loop vectorizes.
                float vlo = std::numeric_limits<float>::infinity(), vhi = -vlo;
                constexpr float kMax = std::numeric_limits<float>::max();
                std::int64_t nonFinite = 0;
                for (float v : buf) {
                    const bool finite = v >= -kMax && v <= kMax;
                    vlo = finite && v < vlo ? v : vlo;
                    vhi = finite && v > vhi ? v : vhi;
                    nonFinite += finite ? 0 : 1;
                }
                m.nonFinite += nonFinite;
                m.lo = std::min(m.lo, double(vlo));
                m.hi = std::max(m.hi, double(vhi));
            }
            return m;
        },
        [](MinMax a, const MinMax& b) {
            return MinMax{std::min(a.lo, b.lo), std::max(a.hi, b.hi), a.unreadVoxels + b.unreadVoxels, a.nonFinite + b.nonFinite};
        });
    Scan s;
    s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    s.anyFinite = mm.lo <= mm.hi;
    s.lo = s.anyFinite ? mm.lo : 0;
    s.hi = s.anyFinite ? mm.hi : 0;
    s.unreadVoxels = mm.unreadVoxels;
    s.nonFinite = mm.nonFinite;
    s.storedBytes = std::uint64_t(info.voxelCount() - mm.unreadVoxels) * dtypeSize(info.dtype);
    s.io = source.ioCounters();
    s.io.bytesRead -= before.bytesRead;
    s.io.bytesDecoded -= before.bytesDecoded;
    s.io.cacheHits -= before.cacheHits;
    s.io.cacheMisses -= before.cacheMisses;
    s.threads = stages::workerThreads(); // (under the limit above: what --threads left of the cores)
    return s;
}

int runInfo(const InfoOptions& o)
{
    OpenOptions options;
    options.allowExternalFiles = o.allowExternalFiles;
    options.dims = o.dims;
    options.dtype = o.dtype;
    options.timeStep = o.timeStep;
    const std::unique_ptr<VolumeSource> source = openVolume(o.input, options);
    const VolumeInfo& info = source->info();

    const std::string format = info.format.empty() ? std::string("raw") : info.format;
    // A store's levels of detail, each as `render --lod K` reads it.
    std::vector<Index3> levels;
    if (format == "brick store") {
        const std::unique_ptr<OpenedStore> store = openStore(splitVolumeSpec(o.input).file, options);
        for (const LevelGeometry& g : store->geometry) levels.push_back(g.dims);
    }
    const std::int64_t bytes = info.voxelCount() * static_cast<std::int64_t>(dtypeSize(info.dtype));
    Vec3d upper{};
    for (int a = 0; a < 3; ++a) {
        upper[a] = info.origin[a] + static_cast<double>(info.dims[a] - 1) * info.spacing[a];
    }
    const bool stored = info.valueRange.has_value();
    // (a plain Scan, read where o.scan: GCC 12 warns about std::optional<Scan>'s payload in the json below)
    const Scan scan = o.scan ? scanVolume(*source, o.threads, o.block) : Scan{};
    // A scan reads every voxel: its range is the value range, and its figures are all that
    // was read (no earlier pass filled the chunk cache).
    std::optional<std::pair<double, double>> finite;
    if (!o.scan || stored) {
        finite = finiteRange(*source);
    } else if (scan.anyFinite) {
        finite = std::pair<double, double>{scan.lo, scan.hi};
    }
    const std::pair<double, double> range = finite.value_or(std::pair<double, double>{0, 0});

    if (o.json) {
        nlohmann::ordered_json j;
        j["input"] = o.input;
        j["format"] = format;
        j["dims"] = {info.dims[0], info.dims[1], info.dims[2]};
        j["voxels"] = info.voxelCount();
        j["dtype"] = std::string(dtypeName(info.dtype));
        j["bytes"] = bytes;
        j["spacing"] = {info.spacing[0], info.spacing[1], info.spacing[2]};
        j["origin"] = {info.origin[0], info.origin[1], info.origin[2]};
        j["bounds"] = {{"min", {info.origin[0], info.origin[1], info.origin[2]}},
                       {"max", {upper[0], upper[1], upper[2]}}};
        if (info.chunk) {
            j["chunking"] = {(*info.chunk)[0], (*info.chunk)[1], (*info.chunk)[2]};
        } else {
            j["chunking"] = nullptr; // contiguous
        }
        j["filters"] = info.filters;
        j["read_path"] = info.readPath;
        if (!levels.empty()) {
            j["levels"] = nlohmann::ordered_json::array();
            for (const Index3& d : levels) j["levels"].push_back({d[0], d[1], d[2]});
        }
        if (finite) {
            j["value_range"] = {range.first, range.second};
        } else {
            j["value_range"] = nullptr; // no finite voxel
        }
        j["value_range_source"] = stored ? "stored" : "scanned";
        if (o.scan) {
            j["scan"] = {{"seconds", scan.seconds}, {"threads", scan.threads},
                         {"range", scan.anyFinite ? nlohmann::ordered_json{scan.lo, scan.hi} : nlohmann::ordered_json()},
                         {"stored_bytes", scan.storedBytes}, {"unread_voxels", scan.unreadVoxels}, {"non_finite_voxels", scan.nonFinite}, {"bytes_read", scan.io.bytesRead},
                         {"bytes_decoded", scan.io.bytesDecoded}, {"cache_hits", scan.io.cacheHits},
                         {"cache_misses", scan.io.cacheMisses},
                         {"decoded_gb_per_s", double(scan.storedBytes) / scan.seconds * 1e-9}};
        }
        std::cout << j.dump() << '\n';
        return 0;
    }

    std::string filters;
    for (const std::string& f : info.filters) {
        filters += (filters.empty() ? "" : ", ") + f;
    }
    const std::vector<std::pair<std::string, std::string>> rows = {
        {"input", o.input},
        {"format", format},
        {"dims", std::to_string(info.dims[0]) + " " + std::to_string(info.dims[1]) + " " +
                     std::to_string(info.dims[2]) + " (" + std::to_string(info.voxelCount()) + " voxels)"},
        {"dtype", std::string(dtypeName(info.dtype)) +
                      (info.dtype == DType::F64 ? " (read as float32: values beyond +-3.4028235e38 as +-Inf)" : "")},
        {"bytes", std::to_string(bytes) + " (" + humanBytes(bytes) + ")"},
        {"spacing", triple(info.spacing)},
        {"origin", triple(info.origin)},
        {"bounds", triple(info.origin) + " .. " + triple(upper)},
        {"chunking", info.chunk ? std::to_string((*info.chunk)[0]) + " " + std::to_string((*info.chunk)[1]) + " " +
                                      std::to_string((*info.chunk)[2])
                                : std::string("contiguous")},
        {"filters", filters.empty() ? std::string("none") : filters},
        {"read path", info.readPath.empty() ? std::string("direct") : info.readPath},
        {"value range", finite ? number(range.first) + " .. " + number(range.second) + (stored ? " (stored)" : " (scanned)")
                               : std::string("none: no finite voxel (all NaN or +-inf)")},
    };
    std::vector<std::pair<std::string, std::string>> all = rows;
    if (!levels.empty()) {
        std::string text = std::to_string(levels.size()) + " (";
        for (std::size_t k = 0; k < levels.size(); ++k) text += (k ? ", " : "") + dimsText(levels[k]);
        all.insert(all.begin() + 3, {"levels", text + ")"});
    }
    if (o.scan) {
        char line[512];
        std::string exact = scan.anyFinite ? "exact range " + number(scan.lo) + " .. " + number(scan.hi) : "no finite voxel";
        if (scan.nonFinite > 0 && scan.anyFinite) exact += ", " + std::to_string(scan.nonFinite) + " voxels NaN or +-Inf";
        const std::string unread = scan.unreadVoxels == 0 ? std::string()
                                   : " (" + std::to_string(scan.unreadVoxels) + " voxels in chunks never written: the fill value, not read)";
        std::snprintf(line, sizeof line, "%.3f s on %d threads, %.2f GB/s of voxels, %s read from the file, %s decoded%s, %s",
                      scan.seconds, scan.threads, double(scan.storedBytes) / scan.seconds * 1e-9,
                      humanBytes(std::int64_t(scan.io.bytesRead)).c_str(), humanBytes(std::int64_t(scan.io.bytesDecoded)).c_str(),
                      unread.c_str(), exact.c_str());
        all.emplace_back("scan", line);
    }
    std::size_t width = 0;
    for (const auto& [key, value] : all) {
        width = std::max(width, key.size());
    }
    for (const auto& [key, value] : all) {
        std::cout << key << ':' << std::string(width - key.size() + 1, ' ') << value << '\n';
    }
    return 0;
}

} // namespace

Runner addInfo(CLI::App& app)
{
    auto o = std::make_shared<InfoOptions>();
    CLI::App* sub = subcommandOf(app, "info", "Describe a volume: shape, type, geometry, layout, value range");
    sub->add_option("input", o->input,
                    "file.h5:/dataset (or file.h5:dataset; 4-D with --time), a brick store, NRRD, .npy, a raw file or its "
                    ".json sidecar; f64 is read as float32, values beyond its range as +-Inf")->required();
    addParsed(sub, "--dims", o->dims, parseIndex3, "raw file without sidecar: size X,Y,Z")->type_name("X,Y,Z");
    addChoice(sub, "--dtype", o->dtype, dtypeNames(), "raw file without sidecar: the voxel type", canonicalDType);
    addTimeOption(sub, o->timeStep);
    sub->add_flag("--json", o->json, "print one JSON object instead of aligned lines");
    sub->add_flag("--allow-external-files", o->allowExternalFiles,
                  "read files the input refers to (a sidecar's file, an NRRD data file, HDF5 external storage) outside its folder");
    sub->add_flag("--scan", o->scan, "read every voxel (in --block boxes, in parallel): exact range, read speed, chunk check");
    sub->add_option("--threads", o->threads, "--scan: threads (default 0: all cores)")->check(CLI::Range(0, 4096));
    sub->add_option("--block", o->block, "--scan: box edge in voxels")->check(CLI::Range(1, 1024))->capture_default_str();
    return [o] { return runInfo(*o); };
}

} // namespace vx::cli
