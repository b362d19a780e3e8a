/// @file tools/cli_util.hpp
/// @brief Parsing helpers shared by the subcommands: "X,Y,Z" triples and "LO,HI" pairs with
///        one-line errors naming the option. Host compilers only.
#pragma once

#include <array>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <vector>

#include "pipeline/error.hpp"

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

template <std::size_t N>
std::array<double, N> parseDoubles(const std::string& text, const std::string& option)
{
    const auto parts = splitCommas(text);
    if (parts.size() != N)
        throw InputError(option + ": expected " + std::to_string(N) + " comma-separated numbers, got '" + text + "'");
    std::array<double, N> out{};
    for (std::size_t i = 0; i < N; ++i) {
        char* end = nullptr;
        errno = 0;
        out[i] = std::strtod(parts[i].c_str(), &end);
        if (parts[i].empty() || *end != '\0' || errno == ERANGE || !std::isfinite(out[i]))
            throw InputError(option + ": '" + parts[i] + "' is not a finite number");
    }
    return out;
}

template <std::size_t N>
std::array<std::int64_t, N> parseInts(const std::string& text, const std::string& option)
{
    const auto parts = splitCommas(text);
    if (parts.size() != N)
        throw InputError(option + ": expected " + std::to_string(N) + " comma-separated integers, got '" + text + "'");
    std::array<std::int64_t, N> out{};
    for (std::size_t i = 0; i < N; ++i) {
        char* end = nullptr;
        errno = 0;
        const long long v = std::strtoll(parts[i].c_str(), &end, 10);
        if (parts[i].empty() || *end != '\0' || errno == ERANGE)
            throw InputError(option + ": '" + parts[i] + "' is not an integer");
        out[i] = v;
    }
    return out;
}

} // namespace vx::cli
