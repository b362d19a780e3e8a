/// @file storage/posix_file.hpp
/// @brief The POSIX file pieces storage/ shares (and stages/ for images it reads): a move-only
///        descriptor, the one way input files are opened, checked positional reads and
///        writes, and the one read-only file mapping. Host compilers only.
///
/// Error tier: short reads of what the header promised are the input's fault (InputError,
/// "truncated?"); failing system calls are vx::Error. pread/pwrite need no lock, so readers
/// that use them are thread-safe.
#pragma once

#include <unistd.h>

#include <cerrno>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <span>
#include <streambuf>
#include <string>
#include <utility>
#include <vector>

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

/// An input file open for reading, and its size when it was opened.
struct InputFile {
    Fd fd;
    std::int64_t size = 0;
};

/// The one way voxstream opens a file it reads: without blocking (O_NONBLOCK: open() of a FIFO
/// waits for a writer, forever), then only a regular file is accepted (a FIFO, device or
/// socket would block or never end on read). `suffix` ends each message (who named the file).
/// @throw vx::InputError "<path>: no such file", "is a folder, not a regular file", "not a
///        regular file (a FIFO)", "cannot open (...)"; vx::Error when fstat fails.
InputFile openInput(const std::filesystem::path& path, const std::string& suffix = {});

/// The whole of a small input file (opened with openInput). @throw vx::InputError naming it,
/// with tooLarge ("larger than 1 MiB, not a raw sidecar") when it holds more than maxBytes.
std::string readSmallFile(const std::filesystem::path& path, std::size_t maxBytes, const std::string& tooLarge);

/// An istream's buffer over a descriptor, from its first byte (parsers that read a header as
/// a stream). Read errors end the stream; tellg() works, other seeks do not.
class FdStreamBuf : public std::streambuf {
public:
    explicit FdStreamBuf(int fd) : m_fd(fd), m_buffer(64u << 10) {}

protected:
    int_type underflow() override;
    pos_type seekoff(off_type off, std::ios_base::seekdir dir, std::ios_base::openmode which) override;

private:
    int m_fd;
    std::int64_t m_pos = 0; ///< file offset of the byte after the buffer's contents
    std::vector<char> m_buffer;
};

/// A whole file mapped read-only (move-only). Reading a mapped range costs page-table updates
/// instead of a copy out of the page cache (pread), which matters for chunk-sized reads.
///
/// A file may shrink while it is mapped (another program truncates or rewrites it): touching
/// a page past its new end raises SIGBUS, which would kill the process. Every MappedFile is
/// registered with one SIGBUS handler (installed with the first mapping; it passes faults
/// outside our mappings on to the handler before it, or to the default action): a fault inside
/// a mapping maps a page of zeros over the lost page, so the read completes, and marks the
/// mapping lost. Readers check intact() after they used the bytes and report the file as
/// truncated instead of using them. mmap is not on POSIX's list of async-signal-safe calls,
/// but on Linux it is a plain system call that takes no user-space lock.
class MappedFile {
public:
    MappedFile() noexcept = default;
    /// Maps fd's file; an empty mapping (false) when it cannot be mapped (empty file, no address
    /// space, more live mappings than the SIGBUS handler tracks): read with pread then.
    explicit MappedFile(int fd) noexcept;
    MappedFile(const MappedFile&) = delete;
    MappedFile& operator=(const MappedFile&) = delete;
    MappedFile(MappedFile&& o) noexcept
        : m_base(std::exchange(o.m_base, nullptr)), m_size(std::exchange(o.m_size, 0)), m_slot(std::exchange(o.m_slot, -1))
    {
    }
    MappedFile& operator=(MappedFile&& o) noexcept
    {
        if (this != &o) {
            unmap();
            m_base = std::exchange(o.m_base, nullptr);
            m_size = std::exchange(o.m_size, 0);
            m_slot = std::exchange(o.m_slot, -1);
        }
        return *this;
    }
    ~MappedFile() { unmap(); }

    explicit operator bool() const noexcept { return m_base != nullptr; }
    std::size_t size() const noexcept { return m_size; }
    /// Bytes [offset, offset + n) of the file; the caller checked them against size().
    std::span<const std::byte> bytes(std::uint64_t offset, std::size_t n) const noexcept { return {m_base + offset, n}; }
    /// False once a read touched a page the file no longer holds (see the class comment):
    /// bytes read from the mapping since may be zeros instead of the file's.
    bool intact() const noexcept;

    /// Maps the pages of `range` (a bytes() span) now, so that whoever reads them next does
    /// not take the page faults. false: the file no longer holds them (it shrank since it was
    /// mapped).
    bool populate(std::span<const std::byte> range) const noexcept;

private:
    void unmap() noexcept;

    const std::byte* m_base = nullptr;
    std::size_t m_size = 0;
    int m_slot = -1; ///< the SIGBUS handler's entry for this mapping
};

} // namespace vx::storage::posix
