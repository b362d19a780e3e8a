// ProgressBar: one line on stderr, redrawn in place with '\r' at most 10 times a second.
#include "storage/progress.hpp"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace vx::storage {

namespace {

constexpr std::int64_t kRedrawNs = 100'000'000; // 10 redraws a second at most
constexpr int kBarWidth = 24;

/// write(2) until done; errors are ignored (see the class comment).
void writeStderr(const std::string& text) noexcept
{
    std::size_t off = 0;
    while (off < text.size()) {
        const ssize_t n = ::write(STDERR_FILENO, text.data() + off, text.size() - off);
        if (n <= 0) {
            return;
        }
        off += static_cast<std::size_t>(n);
    }
}

std::string clockText(double seconds)
{
    if (!std::isfinite(seconds) || seconds < 0) {
        return "--:--";
    }
    const auto s = static_cast<long long>(seconds + 0.5);
    char buf[32];
    if (s >= 3600) {
        std::snprintf(buf, sizeof buf, "%lld:%02lld:%02lld", s / 3600, (s / 60) % 60, s % 60);
    } else {
        std::snprintf(buf, sizeof buf, "%lld:%02lld", s / 60, s % 60);
    }
    return buf;
}

} // namespace

ProgressBar::ProgressBar(std::string label, std::uint64_t totalBytes, bool enabled, std::string unit)
    : m_label(std::move(label)), m_unit(std::move(unit)), m_total(totalBytes), m_enabled(enabled), m_start(std::chrono::steady_clock::now())
{
    if (m_enabled) {
        draw(false);
    }
}

ProgressBar::~ProgressBar()
{
    abandon();
}

bool ProgressBar::stderrIsTerminal() noexcept
{
    return ::isatty(STDERR_FILENO) == 1;
}

std::string ProgressBar::frame(std::string_view label, std::uint64_t done, std::uint64_t total, double seconds, std::string_view unit)
{
    const double fraction = total > 0 ? std::min(1.0, static_cast<double>(done) / static_cast<double>(total)) : 1.0;
    const int filled = static_cast<int>(fraction * kBarWidth);
    std::string bar(static_cast<std::size_t>(filled), '#');
    bar.append(static_cast<std::size_t>(kBarWidth - filled), '.');
    const double mb = 1e6;
    const double rate = seconds > 0 ? static_cast<double>(done) / seconds : 0.0;
    const double eta = rate > 0 ? static_cast<double>(total - std::min(done, total)) / rate : -1.0;
    char buf[200];
    if (unit.empty())
        std::snprintf(buf, sizeof buf, " [%s] %3d%%  %.1f/%.1f MB  %.1f MB/s  ETA %s", bar.c_str(),
                      static_cast<int>(fraction * 100.0), static_cast<double>(done) / mb, static_cast<double>(total) / mb,
                      rate / mb, clockText(eta).c_str());
    else
        std::snprintf(buf, sizeof buf, " [%s] %3d%%  %llu/%llu %.*s  %.0f %.*s/s  ETA %s", bar.c_str(),
                      static_cast<int>(fraction * 100.0), static_cast<unsigned long long>(done), static_cast<unsigned long long>(total),
                      int(unit.size()), unit.data(), rate, int(unit.size()), unit.data(), clockText(eta).c_str());
    return std::string(label) + buf;
}

void ProgressBar::add(std::uint64_t bytes) noexcept
{
    m_done.fetch_add(bytes, std::memory_order_relaxed);
    if (!m_enabled) {
        return;
    }
    const std::int64_t now =
        std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now() - m_start).count();
    std::int64_t last = m_lastDrawNs.load(std::memory_order_relaxed);
    // One thread wins the slot for this redraw; the rest go back to work.
    if (now - last < kRedrawNs || !m_lastDrawNs.compare_exchange_strong(last, now, std::memory_order_relaxed)) {
        return;
    }
    draw(false);
}

void ProgressBar::finish() noexcept
{
    if (m_enabled) {
        draw(true);
    }
}

void ProgressBar::abandon() noexcept
{
    if (!m_enabled) {
        return;
    }
    try {
        std::lock_guard lock(m_drawMutex);
        if (!m_closed) {
            m_closed = true;
            writeStderr("\n");
        }
    } catch (...) {
        // std::mutex::lock can throw std::system_error; a courtesy line is not worth more.
    }
}

void ProgressBar::draw(bool final) noexcept
{
    try {
        std::unique_lock lock(m_drawMutex, std::defer_lock);
        if (final) {
            lock.lock();
        } else if (!lock.try_lock()) {
            return;
        }
        if (m_closed) {
            return;
        }
        const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - m_start).count();
        std::string text = frame(m_label, done(), m_total, seconds, m_unit);
        // Pad over what the last frame left, so a shorter line leaves no stale characters
        // (no terminal escapes: the line may go to a file with --progress).
        const std::size_t width = text.size();
        if (width < m_lastWidth) {
            text.append(m_lastWidth - width, ' ');
        }
        m_lastWidth = width;
        text.insert(text.begin(), '\r');
        if (final) {
            text += '\n';
            m_closed = true;
        }
        writeStderr(text);
    } catch (...) {
        // Allocation or locking failed: skip this frame.
    }
}

} // namespace vx::storage
