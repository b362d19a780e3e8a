#include "tools/cli_values.hpp"

#include <cctype>
#include <charconv>
#include <cmath>
#include <limits>

#include "pipeline/error.hpp"
#include "storage/dtype.hpp"
#include "storage/volume_detail.hpp"

namespace vx::cli {
namespace {

/// text cut at any of `separators` into fields without their surrounding blanks.
std::vector<std::string_view> splitFields(std::string_view text, std::string_view separators)
{
    std::vector<std::string_view> fields;
    std::size_t start = 0;
    for (std::size_t i = 0; i <= text.size(); ++i) {
        if (i < text.size() && separators.find(text[i]) == std::string_view::npos) continue;
        std::string_view f = text.substr(start, i - start);
        while (!f.empty() && f.front() == ' ') f.remove_prefix(1);
        while (!f.empty() && f.back() == ' ') f.remove_suffix(1);
        fields.push_back(f);
        start = i + 1;
    }
    return fields;
}

/// The whole field as one number (a leading '+' allowed); integers must fit T, doubles be finite.
template <class T> std::optional<T> parseNumber(std::string_view field)
{
    if (field.size() > 1 && field.front() == '+' && field[1] != '-') field.remove_prefix(1);
    T v{};
    const auto [end, ec] = std::from_chars(field.data(), field.data() + field.size(), v);
    if (field.empty() || ec != std::errc() || end != field.data() + field.size()) return std::nullopt;
    if constexpr (std::is_floating_point_v<T>) {
        if (!std::isfinite(v)) return std::nullopt;
    }
    return v;
}

template <class T> Parsed<T> failed(std::string_view text, const std::string& why)
{
    return {std::nullopt, "'" + printableText(text) + "': " + why};
}

/// %g as a limit is printed in messages ("1e-100", "1e+100" reads worse).
std::string limitText(double v)
{
    char buf[32];
    std::snprintf(buf, sizeof buf, "%g", v);
    std::string s(buf);
    if (const auto e = s.find("e+"); e != std::string::npos) s.erase(e + 1, 1);
    return s;
}

} // namespace

Parsed<storage::Index3> parseIndex3(std::string_view text)
{
    const std::vector<std::string_view> fields = splitFields(text, ",xX");
    if (fields.size() != 3) return failed<storage::Index3>(text, "need three integers X,Y,Z");
    storage::Index3 out{};
    for (std::size_t a = 0; a < 3; ++a) {
        const std::optional<std::int64_t> v = parseNumber<std::int64_t>(fields[a]);
        if (!v) return failed<storage::Index3>(text, "'" + printableText(fields[a]) + "' is not an integer");
        if (*v < 1) return failed<storage::Index3>(text, "each size must be >= 1");
        if (*v > storage::kMaxVolumeAxis) return failed<storage::Index3>(text, "each size must be <= 2^31");
        out[a] = *v;
    }
    return {out, {}};
}

Parsed<storage::Vec3d> parseVec3(std::string_view text, double lo, double hi)
{
    const std::vector<std::string_view> fields = splitFields(text, ",");
    if (fields.size() != 3) return failed<storage::Vec3d>(text, "need three numbers X,Y,Z");
    storage::Vec3d out{};
    for (std::size_t a = 0; a < 3; ++a) {
        const std::optional<double> v = parseNumber<double>(fields[a]);
        if (!v) return failed<storage::Vec3d>(text, "'" + printableText(fields[a]) + "' is not a finite number");
        if (!(*v >= lo && *v <= hi))
            return failed<storage::Vec3d>(text, "each value must lie in [" + limitText(lo) + ", " + limitText(hi) + "]");
        out[a] = *v;
    }
    return {out, {}};
}

Parsed<std::pair<double, double>> parseRange(std::string_view text)
{
    using R = std::pair<double, double>;
    const std::vector<std::string_view> fields = splitFields(text, ",");
    if (fields.size() != 2) return {std::nullopt, "expected 2 comma-separated numbers, got '" + printableText(text) + "'"};
    double v[2];
    for (std::size_t i = 0; i < 2; ++i) {
        const std::optional<double> x = parseNumber<double>(fields[i]);
        if (!x) return {std::nullopt, "'" + printableText(fields[i]) + "' is not a finite number"};
        // Found by tests/fuzz: a value beyond float's range became an infinity in the TF table.
        if (std::fabs(*x) > double(std::numeric_limits<float>::max()))
            return {std::nullopt, "'" + printableText(fields[i]) + "' is out of range (magnitude at most 3.4e38)"};
        v[i] = *x;
    }
    return {R{v[0], v[1]}, {}};
}

Parsed<std::uint64_t> parseBytes(std::string_view text)
{
    double v = 0;
    const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
    if (text.empty() || ec != std::errc() || !(v >= 0) || !std::isfinite(v)) return failed<std::uint64_t>(text, "not a size");
    std::string unit(end, text.data() + text.size());
    for (char& c : unit) c = char(std::toupper(static_cast<unsigned char>(c)));
    if (unit.size() > 1 && unit.back() == 'B') unit.pop_back();
    if (unit.size() > 1 && unit.back() == 'I') unit.pop_back();
    double scale = 1;
    if (unit == "K") scale = 1024.0;
    else if (unit == "M") scale = 1024.0 * 1024;
    else if (unit == "G") scale = 1024.0 * 1024 * 1024;
    else if (unit == "T") scale = 1024.0 * 1024 * 1024 * 1024;
    else if (!unit.empty()) return failed<std::uint64_t>(text, "unknown unit (use K, M, G or T)");
    const double bytes = v * scale;
    // (2^64 itself would not convert: 1.8e19 stays below it)
    if (bytes > 1.8e19) return failed<std::uint64_t>(text, "too large");
    return {std::uint64_t(bytes), {}};
}

std::string autoOrIntRange(int lo, int hi)
{
    return "neither auto nor an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]";
}

Parsed<int> parseAutoOrInt(std::string_view text, int lo, int hi)
{
    if (text == "auto") return {-1, {}};
    // Parsed as an integer: a double cast to int is undefined past INT_MAX.
    const std::optional<int> v = parseNumber<int>(text);
    if (!v || *v < lo || *v > hi) return failed<int>(text, autoOrIntRange(lo, hi));
    return {*v, {}};
}

void addGeometryOptions(CLI::App* cmd, std::optional<storage::Vec3d>& spacing, std::optional<storage::Vec3d>& origin)
{
    using storage::detail::kMaxCoordinate;
    using storage::detail::kMinSpacing;
    addParsed(cmd, "--spacing", spacing, [](std::string_view t) { return parseVec3(t, kMinSpacing, kMaxCoordinate); },
              "X,Y,Z voxel spacing (overrides the file's)")
        ->type_name("X,Y,Z");
    addParsed(cmd, "--origin", origin, [](std::string_view t) { return parseVec3(t, -kMaxCoordinate, kMaxCoordinate); },
              "X,Y,Z world position of voxel (0,0,0) (overrides the file's)")
        ->type_name("X,Y,Z");
}

void addTimeOption(CLI::App* cmd, std::optional<std::int64_t>& timeStep)
{
    cmd->add_option("--time", timeStep, "4-D HDF5 dataset (t, z, y, x): the time step T to read, 0..steps-1")
        ->type_name("T")
        ->check(CLI::NonNegativeNumber);
}

Names<storage::DType> dtypeNames()
{
    using storage::DType;
    Names<DType> names;
    for (DType t : {DType::U8, DType::I8, DType::U16, DType::I16, DType::U32, DType::I32, DType::F32, DType::F64})
        names.emplace_back(std::string(storage::dtypeName(t)), t);
    return names;
}

std::string canonicalDType(std::string text)
{
    try {
        return std::string(storage::dtypeName(storage::parseDType(text)));
    } catch (const InputError&) {
        return text;
    }
}

} // namespace vx::cli
