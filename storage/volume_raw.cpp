// Raw back-end: a headerless little-endian file, x fastest, described by a JSON sidecar
// ({"format": "voxstream-raw", "version": 1, ...}) or by OpenOptions.
#include <atomic>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <memory>
#include <mutex>
#include <optional>

#include <nlohmann/json.hpp>

#include "pipeline/atomic_file.hpp"
#include "pipeline/error.hpp"
#include "pipeline/trace.hpp"
#include "storage/dense_box.hpp"
#include "storage/dtype.hpp"
#include "storage/posix_file.hpp"
#include "storage/volume_detail.hpp"

namespace vx::storage::detail {

namespace fs = std::filesystem;

namespace {

constexpr int kSidecarVersion = 1;

using posix::errnoText;
using posix::Fd;
using posix::preadAll;
using posix::pwriteAll;

std::string oneLine(std::string text)
{
    std::replace(text.begin(), text.end(), '\n', ' ');
    return text;
}

// ---- sidecar ----

/// A JSON value quoted in a one-line message: at most 40 characters of it.
std::string shortDump(const nlohmann::json& v)
{
    const std::string text = oneLine(v.dump(-1, ' ', true, nlohmann::json::error_handler_t::replace));
    return text.size() > 40 ? text.substr(0, 40) + "..." : text;
}

using Sidecar = RawSidecar;

template <std::size_t N>
std::array<double, N> numbers(const nlohmann::json& j, const char* key, const std::string& what)
{
    const nlohmann::json& v = j.at(key);
    if (!v.is_array() || v.size() != N) {
        throw InputError(what + ": \"" + key + "\" must be an array of " + std::to_string(N) + " numbers");
    }
    std::array<double, N> out{};
    for (std::size_t i = 0; i < N; ++i) {
        if (!v[i].is_number()) {
            throw InputError(what + ": \"" + key + "\" must be an array of " + std::to_string(N) + " numbers");
        }
        out[i] = v[i].get<double>();
    }
    return out;
}

} // namespace

RawSidecar parseRawSidecar(std::string_view text, const fs::path& path)
{
    const std::string what = path.string();
    nlohmann::json j;
    try {
        j = nlohmann::json::parse(text.begin(), text.end());
    } catch (const nlohmann::json::exception& e) {
        throw InputError(what + ": malformed JSON: " + oneLine(e.what()));
    }
    try {
        if (!j.is_object()) {
            throw InputError(what + ": sidecar must be a JSON object");
        }
        const auto format = j.find("format");
        if (format == j.end() || !format->is_string() || format->get<std::string>() != "voxstream-raw") {
            throw InputError(what + ": not a voxstream raw sidecar (\"format\" must be \"voxstream-raw\")");
        }
        // An integer, compared as one: a float version (1e300) must not be converted to int.
        const auto version = j.find("version");
        if (version == j.end() || !version->is_number_integer() || version->get<std::int64_t>() != kSidecarVersion) {
            throw InputError(what + ": sidecar version " + (version == j.end() ? std::string("(none)") : shortDump(*version)) +
                             " is not supported (need " + std::to_string(kSidecarVersion) + ")");
        }
        Sidecar s;
        s.path = path;
        const auto file = j.find("file");
        if (file == j.end() || !file->is_string()) {
            throw InputError(what + ": \"file\" must be a string naming the raw file");
        }
        const std::string name = file->get<std::string>();
        if (name.empty()) {
            throw InputError(what + ": \"file\" is empty");
        }
        s.rawName = name;
        s.rawFile = fs::path(name).is_absolute() ? fs::path(name) : path.parent_path() / name;
        if (j.contains("dims")) {
            const nlohmann::json& d = j.at("dims");
            if (!d.is_array() || d.size() != 3 || !d[0].is_number_integer() || !d[1].is_number_integer() ||
                !d[2].is_number_integer()) {
                throw InputError(what + ": \"dims\" must be an array of 3 integers");
            }
            s.dims = Index3{d[0].get<std::int64_t>(), d[1].get<std::int64_t>(), d[2].get<std::int64_t>()};
        }
        if (j.contains("dtype")) {
            const nlohmann::json& t = j.at("dtype");
            if (!t.is_string()) {
                throw InputError(what + ": \"dtype\" must be a string (u8, i8, u16, i16, u32, i32, f32 or f64)");
            }
            try {
                s.dtype = parseDType(t.get<std::string>());
            } catch (const InputError& e) {
                throw InputError(what + ": " + oneLine(e.what()));
            }
        }
        if (const auto order = j.find("byte_order"); order != j.end()) {
            if (!order->is_string() || order->get<std::string>() != "little") {
                throw InputError(what + ": byte_order " + shortDump(*order) + " is not supported (need \"little\")");
            }
        }
        if (j.contains("spacing")) {
            const auto v = numbers<3>(j, "spacing", what);
            s.spacing = {v[0], v[1], v[2]};
        }
        if (j.contains("origin")) {
            const auto v = numbers<3>(j, "origin", what);
            s.origin = {v[0], v[1], v[2]};
        }
        if (j.contains("value_range") && !j.at("value_range").is_null()) {
            const auto v = numbers<2>(j, "value_range", what);
            s.valueRange = std::pair{v[0], v[1]};
        }
        // What the sidecar says is checked here, before anything is sized or placed from it.
        VolumeInfo probe;
        probe.spacing = s.spacing;
        probe.origin = s.origin;
        probe.valueRange = s.valueRange;
        if (s.dims) {
            checkedVoxelCount(*s.dims, s.dtype.value_or(DType::F64), what);
            checkedVoxelCount(*s.dims, DType::F64, what); // float buffers sized from dims must fit too
        }
        checkGeometry(probe, what);
        return s;
    } catch (const nlohmann::json::exception& e) {
        throw InputError(what + ": bad sidecar: " + oneLine(e.what()));
    }
}

namespace {

Sidecar readSidecar(const fs::path& path)
{
    // A sidecar is a few hundred bytes; a large file named .json is not one (and is not read whole).
    constexpr std::size_t kMaxSidecarBytes = 1u << 20;
    return parseRawSidecar(posix::readSmallFile(path, kMaxSidecarBytes, "larger than 1 MiB, not a raw sidecar"), path);
}

/// The sidecar describing raw file `path`: "<path>.json", then "<stem>.json" — each only if it
/// names this raw file.
std::optional<Sidecar> findSidecar(const fs::path& path)
{
    std::error_code ec;
    fs::path candidates[2] = {fs::path(path.string() + ".json"), path};
    candidates[1].replace_extension(".json");
    for (const fs::path& c : candidates) {
        if (c == path || !fs::is_regular_file(c, ec)) {
            continue;
        }
        Sidecar s = readSidecar(c);
        if (fs::weakly_canonical(s.rawFile, ec) == fs::weakly_canonical(path, ec)) {
            return s;
        }
    }
    return std::nullopt;
}

std::string lowerExtension(const fs::path& p)
{
    std::string ext = p.extension().string();
    for (char& c : ext) {
        c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    }
    return ext;
}

// ---------------------------------------------------------------------------------------------

class RawVolumeSource final : public VolumeSource {
public:
    RawVolumeSource(const std::string& spec, const OpenOptions& options, const std::string& name);

    const VolumeInfo& info() const noexcept override { return m_info; }
    void read(const Index3& lo, const Index3& count, std::span<float> dst) const override;
    /// Stored bytes are the values: as many decoded as read.
    IoCounters ioCounters() const override { return {m_bytesRead.load(), m_bytesRead.load(), 0, 0}; }

private:
    VolumeInfo m_info;
    mutable std::atomic<std::uint64_t> m_bytesRead{0};
    std::string m_rawName; ///< the raw file's path, for messages
    Fd m_fd;
};

RawVolumeSource::RawVolumeSource(const std::string& spec, const OpenOptions& options, const std::string& name)
{
    m_info.name = name;
    m_info.format = "raw";
    const fs::path path(spec);
    std::error_code ec;
    if (!fs::exists(path, ec)) {
        throw InputError(spec + ": no such file");
    }
    if (fs::is_directory(path, ec)) {
        throw InputError(spec + ": is a folder, not a volume");
    }

    std::optional<Sidecar> sidecar;
    fs::path rawPath = path;
    if (lowerExtension(path) == ".json") {
        sidecar = readSidecar(path);
        rawPath = referencedFile(path, sidecar->rawName, options.allowExternalFiles);
    } else {
        sidecar = findSidecar(path);
    }
    m_rawName = rawPath.string();
    m_info.files.push_back(m_rawName);
    if (sidecar) m_info.files.push_back(sidecar->path.string());

    std::optional<Index3> dims = options.dims ? options.dims : (sidecar ? sidecar->dims : std::nullopt);
    std::optional<DType> dtype = options.dtype ? options.dtype : (sidecar ? sidecar->dtype : std::nullopt);
    if (!dims || !dtype) {
        throw InputError(spec + ": raw volume needs dims and dtype: give them as options or in a sidecar " +
                         path.string() + ".json");
    }
    m_info.dims = *dims;
    m_info.dtype = *dtype;
    if (sidecar) {
        m_info.spacing = sidecar->spacing;
        m_info.origin = sidecar->origin;
        // A stored range describes the sidecar's dtype; a different dtype makes it meaningless.
        if (!options.dtype || options.dtype == sidecar->dtype) {
            m_info.valueRange = sidecar->valueRange;
        }
    }
    // Name where the dims came from: the sidecar, unless the options gave them.
    const std::string dimsFrom = sidecar && !options.dims ? sidecar->path.string() : m_rawName;
    const std::int64_t count = checkedVoxelCount(m_info.dims, m_info.dtype, dimsFrom);
    checkedVoxelCount(m_info.dims, DType::F64, dimsFrom); // float buffers sized from dims must fit too
    checkGeometry(m_info, sidecar ? sidecar->path.string() : m_rawName);

    // A raw file a sidecar names is named with the sidecar: that is where the mistake may be.
    const std::string namedBy = sidecar ? " (the raw file " + sidecar->path.string() + " names)" : std::string();
    posix::InputFile raw = posix::openInput(rawPath, namedBy);
    m_fd = std::move(raw.fd);
    const std::int64_t expected = count * static_cast<std::int64_t>(dtypeSize(m_info.dtype));
    if (raw.size != expected) {
        // Name where the size came from, which is where the mistake may be: options or sidecar.
        const std::string sidecarName = sidecar ? sidecar->path.string() : std::string();
        const std::string dimsSource = options.dims ? "--dims" : sidecarName, dtypeSource = options.dtype ? "--dtype" : sidecarName;
        const std::string from = options.dims && options.dtype ? "from --dims and --dtype"
                                 : dimsSource == dtypeSource ? "as " + sidecarName + " says"
                                                             : "dims from " + dimsSource + ", dtype from " + dtypeSource;
        throw InputError(m_rawName + ": size " + std::to_string(raw.size) + " bytes, expected " + std::to_string(expected) + " for " +
                         dimsText(m_info.dims) + " " + std::string(dtypeName(m_info.dtype)) + " (" + from + ")");
    }
}

void RawVolumeSource::read(const Index3& lo, const Index3& count, std::span<float> dst) const
{
    pipeline::trace::ScopedSpan span("read", -1, dst.size() * dtypeSize(m_info.dtype));
    if (!detail::checkReadBox(m_info, lo, count, dst)) {
        return;
    }
    // Little-endian, as the sidecar says and the host is (storage/dtype.cpp): no swap.
    readDenseBox(m_info.dims, m_info.dtype, false, lo, count, dst, [&](std::int64_t offset, std::span<std::byte> bytes) {
        preadAll(m_fd.get(), bytes.data(), bytes.size(), offset, m_rawName);
        m_bytesRead.fetch_add(bytes.size(), std::memory_order_relaxed);
    });
}

// ---------------------------------------------------------------------------------------------

class RawVolumeWriter final : public VolumeWriter {
public:
    RawVolumeWriter(const std::string& path, const VolumeInfo& info);

    void writeSlab(std::int64_t z0, std::int64_t nz, std::span<const float> values) override;
    void setValueRange(std::pair<double, double> range) override;
    void commit() override;

private:
    VolumeInfo m_info;
    fs::path m_raw;
    fs::path m_sidecar;
    std::unique_ptr<pipeline::AtomicFile> m_rawFile;
    std::unique_ptr<pipeline::AtomicFile> m_sidecarFile;
    std::mutex m_mutex; ///< guards m_written, m_committed, m_info.valueRange
    detail::WrittenSlices m_written;
    bool m_committed = false;
};

RawVolumeWriter::RawVolumeWriter(const std::string& path, const VolumeInfo& info) : m_info(info)
{
    // "x.json" names the sidecar (raw data in "x.raw"); anything else names the raw file.
    if (lowerExtension(path) == ".json") {
        m_sidecar = path;
        m_raw = fs::path(path).replace_extension(".raw");
    } else {
        m_raw = path;
        m_sidecar = path + ".json";
    }
    pipeline::checkOutputs({}, {m_raw.string(), m_sidecar.string()});
    m_info.chunk.reset();
    m_info.filters.clear();

    m_rawFile = std::make_unique<pipeline::AtomicFile>(m_raw);
    m_sidecarFile = std::make_unique<pipeline::AtomicFile>(m_sidecar);
    const std::int64_t bytes = m_info.voxelCount() * static_cast<std::int64_t>(dtypeSize(m_info.dtype));
    // Size the file up front so slabs may arrive in any order (unwritten parts read as 0).
    if (::ftruncate(m_rawFile->fd(), static_cast<off_t>(bytes)) != 0) {
        throw Error(m_raw.string() + ": cannot write: cannot size to " + std::to_string(bytes) + " bytes: " + errnoText());
    }
    m_written.reset(m_info.dims[2]);
}

void RawVolumeWriter::writeSlab(std::int64_t z0, std::int64_t nz, std::span<const float> values)
{
    const Index3& d = m_info.dims;
    VX_CHECK(z0 >= 0 && nz >= 0 && z0 + nz <= d[2]);
    VX_CHECK(values.size() == static_cast<std::size_t>(nz * d[1] * d[0]));
    {
        std::lock_guard lock(m_mutex);
        VX_CHECK(!m_committed);
    }
    const std::size_t esize = dtypeSize(m_info.dtype);
    const std::int64_t offset = z0 * d[1] * d[0] * static_cast<std::int64_t>(esize);
    const std::string what = m_raw.string() + ": cannot write";
    if (m_info.dtype == DType::F32) {
        pwriteAll(m_rawFile->fd(), values.data(), values.size_bytes(), offset, what);
    } else {
        // Convert in blocks so a large slab does not double its memory.
        constexpr std::size_t kBlock = 1u << 20;
        std::vector<std::byte> buffer;
        for (std::size_t i = 0; i < values.size(); i += kBlock) {
            const std::size_t n = std::min(kBlock, values.size() - i);
            buffer.resize(n * esize);
            convertFromFloat(m_info.dtype, values.subspan(i, n), buffer);
            pwriteAll(m_rawFile->fd(), buffer.data(), buffer.size(), offset + static_cast<std::int64_t>(i * esize), what);
        }
    }
    std::lock_guard lock(m_mutex);
    m_written.mark(z0, nz);
}

void RawVolumeWriter::setValueRange(std::pair<double, double> range)
{
    VolumeInfo probe;
    probe.valueRange = range;
    checkGeometry(probe, m_raw.string());
    std::lock_guard lock(m_mutex);
    m_info.valueRange = range;
}

void RawVolumeWriter::commit()
{
    std::lock_guard lock(m_mutex);
    VX_CHECK(!m_committed);
    m_written.checkComplete(m_raw.string());
    nlohmann::ordered_json j;
    j["format"] = "voxstream-raw";
    j["version"] = kSidecarVersion;
    j["file"] = m_raw.filename().string();
    j["dims"] = {m_info.dims[0], m_info.dims[1], m_info.dims[2]};
    j["dtype"] = std::string(dtypeName(m_info.dtype));
    j["byte_order"] = "little";
    j["spacing"] = {m_info.spacing[0], m_info.spacing[1], m_info.spacing[2]};
    j["origin"] = {m_info.origin[0], m_info.origin[1], m_info.origin[2]};
    if (m_info.valueRange) {
        j["value_range"] = {m_info.valueRange->first, m_info.valueRange->second};
    }
    // One key per line, arrays inline: easy to read and to diff.
    std::string text = "{\n";
    std::size_t n = 0;
    for (const auto& [key, value] : j.items()) {
        text += "  " + nlohmann::json(key).dump() + ": " + value.dump() + (++n < j.size() ? ",\n" : "\n");
    }
    text += "}\n";
    m_sidecarFile->write(text);
    // Data durable and in place first; the sidecar last, so a sidecar never describes a
    // missing or partial raw file.
    m_rawFile->commit();
    m_sidecarFile->commit();
    m_committed = true;
}

} // namespace

std::unique_ptr<VolumeSource> openRawVolume(const std::string& path, const OpenOptions& options,
                                            const std::string& name)
{
    return std::make_unique<RawVolumeSource>(path, options, name);
}

std::unique_ptr<VolumeWriter> createRawVolume(const std::string& path, const VolumeInfo& info)
{
    return std::make_unique<RawVolumeWriter>(path, info);
}

} // namespace vx::storage::detail
