/// @file tools/cli_util.hpp
/// @brief Parsing helpers for the subcommands' options ("LO,HI" pairs, byte sizes) with
///        one-line errors naming the option; "X,Y,Z" triples are storage::parseIndex3/parseVec3.
///        Host compilers only.
#pragma once

#include <array>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cctype>
#include <cstdlib>
#include <limits>
#include <string>
#include <vector>

#include "pipeline/error.hpp"
#include "storage/dtype.hpp"

namespace vx::cli {

inline std::vector<std::string> splitCommas(const std::string& text)
{
    std::vector<std::string> parts;
    std::string cur;
    for (char c : text) {
        if (c == ',') {
            parts.push_back(cur);
            cur.clear();
        } else if (c != ' ') {
            cur += c;
        }
    }
    parts.push_back(cur);
    return parts;
}

/// N comma-separated finite numbers of magnitude at most FLT_MAX.
template <std::size_t N>
std::array<double, N> parseDoubles(const std::string& text, const std::string& option)
{
    const auto parts = splitCommas(text);
    if (parts.size() != N)
        throw InputError(option + ": expected " + std::to_string(N) + " comma-separated numbers, got '" + storage::printableText(text) + "'");
    std::array<double, N> out{};
    for (std::size_t i = 0; i < N; ++i) {
        char* end = nullptr;
        errno = 0;
        out[i] = std::strtod(parts[i].c_str(), &end);
        if (parts[i].empty() || *end != '\0' || errno == ERANGE || !std::isfinite(out[i]))
            throw InputError(option + ": '" + storage::printableText(parts[i]) + "' is not a finite number");
        // Voxels are float32 and so are the tables built from these values (--tf-range): a
        // value beyond float's range would become an infinity there (found by tests/fuzz).
        if (std::fabs(out[i]) > double(std::numeric_limits<float>::max()))
            throw InputError(option + ": '" + storage::printableText(parts[i]) + "' is out of range (magnitude at most 3.4e38)");
    }
    return out;
}

/// "1073741824", "512M", "1.5G", "64KiB": bytes (K/M/G/T are powers of 1024).
inline std::uint64_t parseBytes(const std::string& text, const std::string& option)
{
    char* end = nullptr;
    errno = 0;
    const double v = std::strtod(text.c_str(), &end);
    if (text.empty() || end == text.c_str() || errno == ERANGE || !(v >= 0) || !std::isfinite(v))
        throw InputError(option + ": '" + storage::printableText(text) + "' is not a size");
    std::string unit(end);
    for (char& c : unit) c = char(std::toupper(static_cast<unsigned char>(c)));
    if (unit.size() > 1 && unit.back() == 'B') unit.pop_back();
    if (unit.size() > 1 && unit.back() == 'I') unit.pop_back();
    double scale = 1;
    if (unit == "K") scale = 1024.0;
    else if (unit == "M") scale = 1024.0 * 1024;
    else if (unit == "G") scale = 1024.0 * 1024 * 1024;
    else if (unit == "T") scale = 1024.0 * 1024 * 1024 * 1024;
    else if (!unit.empty()) throw InputError(option + ": unknown unit in '" + storage::printableText(text) + "' (use K, M, G or T)");
    const double bytes = v * scale;
    if (bytes > 1.8e19) throw InputError(option + ": '" + storage::printableText(text) + "' is too large");
    return std::uint64_t(bytes);
}

} // namespace vx::cli
