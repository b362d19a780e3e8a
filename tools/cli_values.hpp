/// @file tools/cli_values.hpp
/// @brief Option values as text: one parser per kind ("X,Y,Z", "LO,HI", byte sizes, "auto" or
///        a number, enum names) and the CLI11 registrations built on them, so that the
///        subcommands get typed values and bad text fails the command line. Host compilers only.
///
/// A parser returns the value or a phrase that quotes the text ("'64,64': need three integers
/// X,Y,Z"). Registered through addParsed or addChoice, the phrase becomes a CLI11 validation
/// error, "--dims: '64,64': need three integers X,Y,Z", which main prints as one line (exit 2)
/// before any file is opened or any rank talks to another.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <CLI/CLI.hpp>

#include "storage/volume.hpp"

namespace vx::cli {

/// A parsed value, or why the text is not one.
template <class T> struct Parsed {
    std::optional<T> value;
    std::string error; ///< set when value is empty
};

/// "X,Y,Z" (also "XxYxZ"): three integers, each in [1, 2^31].
Parsed<storage::Index3> parseIndex3(std::string_view text);

/// "X,Y,Z": three finite numbers, each in [lo, hi].
Parsed<storage::Vec3d> parseVec3(std::string_view text, double lo, double hi);

/// "LO,HI": two finite numbers of magnitude at most FLT_MAX (values and the tables built from
/// them are float32, where a larger one would become an infinity). LO < HI is not checked.
Parsed<std::pair<double, double>> parseRange(std::string_view text);

/// "1073741824", "512M", "1.5G", "64KiB": bytes (K, M, G, T are powers of 1024).
Parsed<std::uint64_t> parseBytes(std::string_view text);

/// "auto" (-1) or an integer in [lo, hi] (lo >= 0).
Parsed<int> parseAutoOrInt(std::string_view text, int lo, int hi);

/// The phrase for an "auto or a number" option that parseAutoOrInt(text, lo, hi) refuses.
std::string autoOrIntRange(int lo, int hi);

/// Registers option `name`: its text goes through parse (a CLI11 check: bad text fails the
/// command line with "name: <why>"), and the value into out (T or std::optional<T>). out must
/// outlive the app's parse. Defaults are out's value; say them with ->default_str().
template <class Out, class Parse>
CLI::Option* addParsed(CLI::App* cmd, const std::string& name, Out& out, Parse parse, const std::string& help)
{
    CLI::Option* opt = cmd->add_option_function<std::string>(
        name, [&out, parse](const std::string& text) { out = parse(text).value.value(); }, help);
    opt->check(CLI::Validator([parse](std::string& text) { return parse(text).error; }, std::string()));
    return opt;
}

/// The names an enum-like option takes, in the order help lists them.
template <class E> using Names = std::vector<std::pair<std::string, E>>;

/// The name of value v in names (the first, if several name it).
template <class E> const std::string& nameOf(const Names<E>& names, E v)
{
    for (const auto& [name, value] : names)
        if (value == v) return name;
    return names.front().first; // unreachable for a value the option can take
}

/// Registers an option that takes one of names (CLI::IsMember, then CLI::Transformer to the
/// value): bad text fails with "name: X not in {a,b}". canonical, if given, maps the text
/// to a name first (other spellings of the same value). Help shows out's name as the default.
template <class E, class Out>
CLI::Option* addChoice(CLI::App* cmd, const std::string& name, Out& out, const Names<E>& names, const std::string& help,
                       std::function<std::string(std::string)> canonical = {})
{
    std::string listed;
    for (const auto& n : names) listed += (listed.empty() ? "" : "|") + n.first;
    CLI::Option* opt = cmd->add_option_function<E>(name, [&out](const E& v) { out = v; }, help);
    CLI::Validator member = canonical ? CLI::IsMember(names, canonical) : CLI::IsMember(names);
    opt->transform((member & CLI::Transformer(names)).description(""));
    opt->type_name(listed);
    if constexpr (std::is_same_v<Out, E>) opt->default_str(nameOf(names, out));
    return opt;
}

/// --spacing X,Y,Z and --origin X,Y,Z (overrides of the input's geometry) into spacing and
/// origin, in the bounds storage::detail::checkGeometry holds a file to: render, profile and
/// brick take them alike.
void addGeometryOptions(CLI::App* cmd, std::optional<storage::Vec3d>& spacing, std::optional<storage::Vec3d>& origin);

/// --time T (storage::OpenOptions::timeStep): the time step of a 4-D HDF5 dataset.
void addTimeOption(CLI::App* cmd, std::optional<std::int64_t>& timeStep);

/// Every dtype under its name (dtypeName), for --dtype.
Names<storage::DType> dtypeNames();
/// text as dtypeName spells it when storage::parseDType knows it (numpy's "float32" is "f32"),
/// else unchanged: --dtype takes what sidecars take, through the one parser.
std::string canonicalDType(std::string text);

} // namespace vx::cli
