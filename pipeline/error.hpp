/// @file pipeline/error.hpp
/// @brief The project's exception tiers (STYLE.md habit 4). Host compilers only.
///
/// InputError: the user's input is wrong (missing file, bad dataset, malformed JSON, absurd
/// sizes): the CLI prints its one-line message and exits 2. Error: anything else that is
/// recoverable (I/O failure, library error): exit 1. Invariant violations use VX_CHECK.
#pragma once

#include <stdexcept>
#include <string>
#include <string_view>

namespace vx {

class Error : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

/// Bad input named by the message ("vol.h5:/density: dataset is 2-D, need 3-D").
class InputError : public Error {
public:
    using Error::Error;
};

[[noreturn]] void checkFailed(const char* expr, const char* file, int line);

/// Text from a file or the command line as quoted in a one-line message: control bytes as
/// '?', at most 60 characters ("..." marks the cut).
std::string printableText(std::string_view text);

/// A number as a one-line message quotes it: the shortest text that reads back as the same
/// value, so two values that differ never print alike ("0.99999994", "1e-45"). A float
/// prints as the float it is, not as the double it widens to.
std::string numberText(double v);
std::string numberText(float v);

} // namespace vx

/// Invariant check that stays on in release builds: these guard memory safety.
#define VX_CHECK(expr) ((expr) ? (void)0 : ::vx::checkFailed(#expr, __FILE__, __LINE__))
#ifndef NDEBUG
#  define VX_DCHECK(expr) VX_CHECK(expr)
#else
#  define VX_DCHECK(expr) ((void)0)
#endif
