/// @file storage/progress.hpp
/// @brief A one-line progress bar on stderr for long conversions (`voxstream brick`): bytes
///        done / total, MB/s, ETA, redrawn at most 10 times a second. Host compilers only.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>
#include <string_view>

namespace vx::storage {

/// Thread-safe: add() may be called from many worker threads; at most one of them redraws,
/// the others return at once. Nothing is ever drawn when constructed disabled. Drawing
/// errors (a closed stderr) are ignored: progress is a courtesy.
class ProgressBar {
public:
    /// enabled: callers pass `forced || stderrIsTerminal()`, so a pipe gets nothing unless asked.
    /// unit: what is counted where it is not bytes ("rays"): counts and rates then print as
    /// whole numbers of it.
    ProgressBar(std::string label, std::uint64_t totalBytes, bool enabled, std::string unit = {});
    ProgressBar(const ProgressBar&) = delete;
    ProgressBar& operator=(const ProgressBar&) = delete;
    /// Ends the line (as abandon()) if finish() was not called.
    ~ProgressBar();

    /// Counts bytes done; redraws when the last redraw is at least 100 ms old.
    void add(std::uint64_t bytes) noexcept;
    /// Draws the final state and ends the line. Once; later calls do nothing.
    void finish() noexcept;
    /// Ends the line where it stands (after an error), so the error prints on its own line.
    void abandon() noexcept;

    bool enabled() const noexcept { return m_enabled; }
    std::uint64_t done() const noexcept { return m_done.load(std::memory_order_relaxed); }

    static bool stderrIsTerminal() noexcept;
    /// One frame, without the leading carriage return:
    /// "brick [##########..........]  50%  128.0/256.0 MB  85.3 MB/s  ETA 0:02"; with a unit,
    /// "reference [...]  50%  8192/16384 rays  4096 rays/s  ETA 0:02".
    static std::string frame(std::string_view label, std::uint64_t done, std::uint64_t total, double seconds,
                             std::string_view unit = {});

private:
    void draw(bool final) noexcept;

    std::string m_label;
    std::string m_unit;
    std::uint64_t m_total;
    bool m_enabled;
    std::chrono::steady_clock::time_point m_start;
    std::atomic<std::uint64_t> m_done{0};
    std::atomic<std::int64_t> m_lastDrawNs{0}; ///< since m_start
    std::mutex m_drawMutex;
    bool m_closed = false; ///< guarded by m_drawMutex
    std::size_t m_lastWidth = 0;
};

} // namespace vx::storage
