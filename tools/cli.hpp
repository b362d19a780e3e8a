/// @file tools/cli.hpp
/// @brief The voxstream subcommands. Each add* registers its options on the app and returns
///        the function main() calls when that subcommand was chosen. Host compilers only.
///
/// Runners throw vx::InputError for bad input (main prints one line, exits 2) and vx::Error
/// for other failures (exit 1); they never call exit().
#pragma once

#include <functional>
#include <string>

#include <CLI/CLI.hpp>

namespace vx::cli {

using Runner = std::function<int()>;

/// A note for the user (worth knowing, not an error): "voxstream COMMAND: note: TEXT".
/// Notes are held until the command has succeeded (main prints them, printNotes), so that a
/// run that fails says its one error line alone. The ranks of a job leave them to rank 0.
void note(const std::string& command, const std::string& text);
/// Prints the notes held, once; main calls it after a command succeeded.
void printNotes();

Runner addMake(CLI::App& app);
Runner addInfo(CLI::App& app);
Runner addRender(CLI::App& app);
Runner addBrick(CLI::App& app);
Runner addProfile(CLI::App& app);
Runner addCompare(CLI::App& app);

} // namespace vx::cli
