// openVolume / createVolume: choose the back-end from the spec, plus the checks the back-ends
// share.
#include <unistd.h>

#include <cctype>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstring>
#include <algorithm>
#include <limits>

#include "pipeline/error.hpp"
#include "storage/dtype.hpp"
#include "storage/posix_file.hpp"
#include "storage/volume.hpp"
#include "storage/brick_store.hpp"
#include "storage/store_reader.hpp"
#include "storage/volume_detail.hpp"
#include "storage/volume_spec.hpp"

namespace vx::storage {

namespace fs = std::filesystem;

namespace {

/// ".nrrd" for "dir/Head.NRRD".
std::string lowerExtension(const std::string& file)
{
    std::string ext = fs::path(file).extension().string();
    for (char& c : ext) {
        c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    }
    return ext;
}

bool namedAsHdf5(const std::string& file)
{
    const std::string ext = lowerExtension(file);
    return ext == ".h5" || ext == ".hdf5" || ext == ".hdf" || ext == ".he5" || ext == ".nc";
}

} // namespace

VolumeSpec splitVolumeSpec(std::string_view spec)
{
    const std::size_t colon = spec.find(":/");
    if (colon != std::string_view::npos) {
        return VolumeSpec{std::string(spec.substr(0, colon)), std::string(spec.substr(colon + 1))};
    }
    // "f.h5:ct", as h5py and ParaView users write it: a path relative to the root.
    for (std::size_t c = spec.find(':'); c != std::string_view::npos && c + 1 < spec.size(); c = spec.find(':', c + 1)) {
        std::string file(spec.substr(0, c));
        if (!namedAsHdf5(file)) continue;
        std::error_code ec;
        if (fs::exists(fs::path(std::string(spec)), ec)) break; // a file whose name holds ':'
        std::string dataset(1, '/'); // (appended: GCC 12 warns, falsely, of "literal" + std::string&&)
        dataset += spec.substr(c + 1);
        return VolumeSpec{std::move(file), std::move(dataset)};
    }
    return VolumeSpec{std::string(spec), {}};
}

std::unique_ptr<VolumeSource> openVolume(std::string_view spec, const OpenOptions& options)
{
    const std::string name(spec);
    const VolumeSpec parts = splitVolumeSpec(spec);
    if (parts.file.empty()) {
        throw InputError("'" + name + "': no file name before ':/'");
    }
    if (parts.isHdf5()) {
        if (options.dims || options.dtype) {
            throw InputError(name + ": dims and dtype options apply to raw files only");
        }
        return detail::openHdf5Volume(parts.file, parts.dataset, name, options);
    }
    if (options.timeStep) {
        throw InputError(name + ": --time applies to 4-D HDF5 datasets (file.h5:/dataset), not to this input");
    }
    const std::string ext = lowerExtension(parts.file);
    if (ext == ".nrrd" || ext == ".nhdr" || ext == ".npy") {
        // These files describe themselves; spacing and origin overrides are the renderer's.
        if (options.dims || options.dtype) {
            throw InputError(name + ": dims and dtype options apply to raw files only");
        }
        return ext == ".npy" ? detail::openNpyVolume(parts.file, name) : detail::openNrrdVolume(parts.file, name, options);
    }
    if (detail::looksLikeHdf5(parts.file)) {
        // A brick store needs no dataset path: its full-resolution level is the volume.
        // Its metadata is checked whole (openStore), and reads are checked against its statistics.
        if (isBrickStore(parts.file)) return std::move(openStore(parts.file, options)->levels[0]);
        detail::throwMissingDatasetPath(parts.file);
    }
    return detail::openRawVolume(parts.file, options, name);
}

std::unique_ptr<VolumeWriter> createVolume(std::string_view spec, const VolumeInfo& info, ExistingFile existing)
{
    const std::string name(spec);
    const VolumeSpec parts = splitVolumeSpec(spec);
    if (parts.file.empty()) {
        throw InputError("'" + name + "': no file name before ':/'");
    }
    detail::checkWriterInfo(info, name);
    if (parts.isHdf5()) {
        if (parts.dataset == "/" || parts.dataset.back() == '/') {
            throw InputError(name + ": name a dataset after ':/', e.g. " + parts.file + ":/density");
        }
        return detail::createHdf5Volume(parts.file, parts.dataset, info, existing);
    }
    // A raw file named like HDF5 is almost always a forgotten ":/dataset".
    const std::string ext = lowerExtension(parts.file);
    if (namedAsHdf5(parts.file)) {
        throw InputError(name + ": name the dataset to write, e.g. " + parts.file + ":/density");
    }
    // NRRD and .npy are read-only here; a raw file under such a name would not read back.
    if (ext == ".nrrd" || ext == ".nhdr" || ext == ".npy") {
        throw InputError(name + ": writing " + ext + " files is not supported (write file.h5:/name or a raw file)");
    }
    return detail::createRawVolume(parts.file, info);
}

void VolumeSource::readStrided(const Index3& lo, const Index3& count, float* dst, std::int64_t strideY, std::int64_t strideZ,
                               BlockSink* sink) const
{
    VX_CHECK(count[0] >= 0 && count[1] >= 0 && count[2] >= 0 && strideY >= count[0] && strideZ >= count[1] * strideY);
    const std::size_t n = std::size_t(count[0] * count[1] * count[2]);
    if (strideY == count[0] && strideZ == count[0] * count[1]) {
        read(lo, count, std::span<float>(dst, n));
    } else {
        std::vector<float> dense(n); // (not thread_local: read() may run other tasks' reads on this thread)
        read(lo, count, dense);
        for (std::int64_t z = 0; z < count[2]; ++z)
            for (std::int64_t y = 0; y < count[1]; ++y)
                std::memcpy(dst + z * strideZ + y * strideY, dense.data() + (z * count[1] + y) * count[0], std::size_t(count[0]) * sizeof(float));
    }
    if (sink && n) sink->written({0, 0, 0}, count);
}

namespace detail {

void byteSwapInPlace(std::span<std::byte> data, std::size_t elemSize) noexcept
{
    if (elemSize < 2) {
        return;
    }
    for (std::size_t i = 0; i + elemSize <= data.size(); i += elemSize) {
        std::reverse(data.begin() + static_cast<std::ptrdiff_t>(i),
                     data.begin() + static_cast<std::ptrdiff_t>(i + elemSize));
    }
}

bool checkReadBox(const VolumeInfo& info, const Index3& lo, const Index3& count, std::span<float> dst)
{
    for (int a = 0; a < 3; ++a) {
        VX_CHECK(lo[a] >= 0 && count[a] >= 0 && lo[a] + count[a] <= info.dims[a]);
    }
    VX_CHECK(dst.size() == static_cast<std::size_t>(count[0] * count[1] * count[2]));
    return !dst.empty();
}

bool looksLikeHdf5(const std::string& path) noexcept
{
    // The signature sits at offset 0 unless a user block precedes it (then at 512, 1024, ...);
    // offset 0 covers every file the tools write and h5py's default.
    static constexpr unsigned char kSignature[8] = {0x89, 'H', 'D', 'F', '\r', '\n', 0x1a, '\n'};
    try {
        const posix::InputFile in = posix::openInput(path);
        unsigned char head[8] = {};
        return posix::preadSome(in.fd.get(), head, sizeof head, 0, path) == sizeof head &&
               std::memcmp(head, kSignature, sizeof head) == 0;
    } catch (const Error&) {
        return false; // the back-end that opens it next reports why
    }
}

fs::path referencedFile(const fs::path& input, const fs::path& named, bool allowExternal)
{
    if (named.native().find('\0') != std::string::npos) {
        // (the system would open the name up to the NUL: another file than the one checked)
        throw InputError(input.string() + ": refers to a file whose name holds a NUL byte");
    }
    const fs::path folder = input.has_parent_path() ? input.parent_path() : fs::path(".");
    const fs::path file = named.is_absolute() ? named : folder / named;
    if (allowExternal) {
        return file;
    }
    std::error_code ec;
    const fs::path root = fs::weakly_canonical(folder, ec);
    const fs::path where = ec ? fs::path() : fs::weakly_canonical(file, ec);
    // Inside: the folder's components are a prefix of the file's (symlinks resolved in both).
    const auto r = std::mismatch(root.begin(), root.end(), where.begin(), where.end()).first;
    if (ec || root.empty() || r != root.end()) {
        // The path as written, one line: control bytes shown as '?'.
        std::string shown = named.string().substr(0, 1024);
        for (char& c : shown) c = std::iscntrl(static_cast<unsigned char>(c)) ? '?' : c;
        throw InputError(input.string() + ": refers to " + shown + ", which lies outside its folder " + folder.string() +
                         " (pass --allow-external-files to read it)");
    }
    return file;
}

namespace {

std::string shortest(double v)
{
    char buf[32];
    const auto [end, ec] = std::to_chars(buf, buf + sizeof buf, v);
    return ec == std::errc() ? std::string(buf, end) : std::to_string(v);
}

std::string listText(std::initializer_list<double> values)
{
    std::string text = "[";
    for (double v : values) {
        text += (text.size() > 1 ? ", " : "") + shortest(v);
    }
    return text + "]";
}

} // namespace

void checkGeometry(const VolumeInfo& info, const std::string& what)
{
    const Vec3d& s = info.spacing;
    const Vec3d& o = info.origin;
    // Bounds: squares of world lengths (camera distance, ray lengths) must stay finite and
    // non-zero, so spacing lies in [1e-100, 1e100] and |origin| <= 1e100; volumes of up to 2^31
    // voxels an axis then span at most about 2e109.
    for (double v : s) {
        if (!std::isfinite(v) || !(v > 0)) {
            throw InputError(what + ": spacing " + listText({s[0], s[1], s[2]}) + " must be finite and > 0");
        }
        if (v < kMinSpacing || v > kMaxCoordinate) {
            throw InputError(what + ": spacing " + listText({s[0], s[1], s[2]}) + " must lie in [1e-100, 1e100]");
        }
    }
    for (double v : o) {
        if (!std::isfinite(v)) {
            throw InputError(what + ": origin " + listText({o[0], o[1], o[2]}) + " must be finite");
        }
        if (std::abs(v) > kMaxCoordinate) {
            throw InputError(what + ": origin " + listText({o[0], o[1], o[2]}) + " must lie in [-1e100, 1e100]");
        }
    }
    if (info.valueRange) {
        const auto [lo, hi] = *info.valueRange;
        if (!std::isfinite(lo) || !std::isfinite(hi) || lo > hi) {
            throw InputError(what + ": value_range " + listText({lo, hi}) + " must be finite with lo <= hi");
        }
        // The renderer maps it onto float32 tables: beyond float's range it would become an
        // infinity and the table position NaN (found by tests/fuzz cli_args for --tf-range).
        constexpr double kFloatMax = double(std::numeric_limits<float>::max());
        if (std::abs(lo) > kFloatMax || std::abs(hi) > kFloatMax) {
            throw InputError(what + ": value_range " + listText({lo, hi}) + " lies outside float32's range");
        }
    }
}

void checkWriterInfo(const VolumeInfo& info, const std::string& what)
{
    checkedVoxelCount(info.dims, info.dtype, what);
    checkGeometry(info, what);
}

} // namespace detail
} // namespace vx::storage
