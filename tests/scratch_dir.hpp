/// @file tests/scratch_dir.hpp
/// @brief A fresh, empty scratch folder for one test case, below the build's test data
///        folder (VX_TEST_DATA_DIR): the one place the test files make them.
#pragma once

#include <filesystem>

namespace vx::test {

/// VX_TEST_DATA_DIR / relative, emptied (what an earlier run left is removed) and created.
inline std::filesystem::path scratchDir(const std::filesystem::path& relative)
{
    const std::filesystem::path dir = std::filesystem::path(VX_TEST_DATA_DIR) / relative;
    std::filesystem::remove_all(dir);
    std::filesystem::create_directories(dir);
    return dir;
}

} // namespace vx::test
