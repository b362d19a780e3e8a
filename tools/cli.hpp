/// @file tools/cli.hpp
/// @brief The voxstream subcommands. Each add* registers its options on the app and returns
///        the function main() calls when that subcommand was chosen. Host compilers only.
///
/// Runners throw vx::InputError for bad input (main prints one line, exits 2) and vx::Error
/// for other failures (exit 1); they never call exit().
#pragma once

#include <functional>

#include <CLI/CLI.hpp>

namespace vx::cli {

using Runner = std::function<int()>;

Runner addMake(CLI::App& app);
Runner addInfo(CLI::App& app);
Runner addRender(CLI::App& app);
Runner addBrick(CLI::App& app);
Runner addProfile(CLI::App& app);
Runner addCompare(CLI::App& app);

} // namespace vx::cli
