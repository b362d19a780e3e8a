/// @file tests/fuzz/fuzz_util.hpp
/// @brief What the fuzz targets share: running a parser so that only vx::InputError (bad
///        input, reported on one line) may escape, and a property check that aborts, so
///        libFuzzer records the input as a crash. Host compilers only.
#pragma once

#include <cstdio>
#include <cstdlib>
#include <exception>
#include <new>
#include <string>

#include "pipeline/error.hpp"

namespace vx::fuzz {

/// A property every accepted input must have; a violation is a bug found by the fuzzer.
#define VX_FUZZ_EXPECT(cond)                                                                                \
    do {                                                                                                   \
        if (!(cond)) {                                                                                     \
            std::fprintf(stderr, "fuzz property failed: %s (%s:%d)\n", #cond, __FILE__, __LINE__);         \
            std::abort();                                                                                  \
        }                                                                                                  \
    } while (0)

/// Runs f(); an InputError is the expected answer to bad bytes, so it must be one line and
/// non-empty (the CLI prints it as such). Any other exception is a bug: it would reach the
/// user as "failed" (exit 1) or, from a thread, terminate the process.
template <class F> void expectOnlyInputErrors(F&& f)
{
    try {
        f();
    } catch (const InputError& e) {
        const std::string m = e.what();
        VX_FUZZ_EXPECT(!m.empty());
        VX_FUZZ_EXPECT(m.find('\n') == std::string::npos);
    } catch (const std::exception& e) {
        std::fprintf(stderr, "fuzz: not an InputError: %s\n", e.what());
        std::abort();
    }
}

} // namespace vx::fuzz
