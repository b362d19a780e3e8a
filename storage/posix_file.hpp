/// @file storage/posix_file.hpp
/// @brief The POSIX file pieces the raw, NRRD and NPY back-ends share: a move-only
///        descriptor and checked positional reads and writes. Host compilers only.
///
/// Error tier: short reads of what the header promised are the input's fault (InputError,
/// "truncated?"); failing system calls are vx::Error. pread/pwrite need no lock, so readers
/// that use them are thread-safe.
#pragma once

#include <unistd.h>

#include <cerrno>
#include <cstdint>
#include <cstring>
#include <string>
#include <utility>

#include "pipeline/error.hpp"

namespace vx::storage::posix {

inline std::string errnoText() { return std::strerror(errno); }

/// A move-only POSIX file descriptor.
class Fd {
public:
    Fd() noexcept = default;
    explicit Fd(int fd) noexcept : m_fd(fd) {}
    Fd(const Fd&) = delete;
    Fd& operator=(const Fd&) = delete;
    Fd(Fd&& other) noexcept : m_fd(std::exchange(other.m_fd, -1)) {}
    Fd& operator=(Fd&& other) noexcept
    {
        if (this != &other) {
            closeNothrow();
            m_fd = std::exchange(other.m_fd, -1);
        }
        return *this;
    }
    ~Fd() { closeNothrow(); }

    int get() const noexcept { return m_fd; }
    /// @throw vx::Error when close reports a failure (a delayed write error on NFS, say).
    void close(const std::string& what)
    {
        if (m_fd >= 0 && ::close(std::exchange(m_fd, -1)) != 0) throw Error(what + ": close failed: " + errnoText());
    }
    void closeNothrow() noexcept
    {
        if (m_fd >= 0) ::close(std::exchange(m_fd, -1)); // nothrow twin: nothing useful to do on failure
    }

private:
    int m_fd = -1;
};

/// Reads up to n bytes at offset (fewer only at the end of the file). @throw vx::Error on I/O errors.
inline std::size_t preadSome(int fd, void* dst, std::size_t n, std::int64_t offset, const std::string& what)
{
    auto* p = static_cast<char*>(dst);
    std::size_t done = 0;
    while (done < n) {
        const ssize_t got = ::pread(fd, p + done, n - done, static_cast<off_t>(offset + static_cast<std::int64_t>(done)));
        if (got < 0) {
            if (errno == EINTR) continue;
            throw Error(what + ": read failed at byte " + std::to_string(offset) + ": " + errnoText());
        }
        if (got == 0) break;
        done += static_cast<std::size_t>(got);
    }
    return done;
}

/// Reads exactly n bytes at offset. @throw vx::InputError on a short file, vx::Error on I/O errors.
inline void preadAll(int fd, void* dst, std::size_t n, std::int64_t offset, const std::string& what)
{
    const std::size_t got = preadSome(fd, dst, n, offset, what);
    if (got != n)
        throw InputError(what + ": file ends early at byte " + std::to_string(offset + static_cast<std::int64_t>(got)) +
                         " (truncated?)");
}

/// Writes exactly n bytes at offset. @throw vx::Error on I/O errors (ENOSPC included).
inline void pwriteAll(int fd, const void* src, std::size_t n, std::int64_t offset, const std::string& what)
{
    const auto* p = static_cast<const char*>(src);
    while (n > 0) {
        const ssize_t put = ::pwrite(fd, p, n, static_cast<off_t>(offset));
        if (put < 0) {
            if (errno == EINTR) continue;
            throw Error(what + ": write failed at byte " + std::to_string(offset) + ": " + errnoText());
        }
        p += put;
        n -= static_cast<std::size_t>(put);
        offset += put;
    }
}

} // namespace vx::storage::posix
