/// @file storage/posix_file.hpp
/// @brief The POSIX file pieces the raw, NRRD and NPY back-ends share: a move-only
///        descriptor and checked positional reads and writes. Host compilers only.
///
/// Error tier: short reads of what the header promised are the input's fault (InputError,
/// "truncated?"); failing system calls are vx::Error. pread/pwrite need no lock, so readers
/// that use them are thread-safe.
#pragma once

#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <span>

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

/// A whole file mapped read-only (move-only). Reading a mapped range costs page-table updates
/// instead of a copy out of the page cache (pread): an 800 KB zstd chunk took 0.10-0.12 ms to
/// pread on this machine and 0.007 ms to fault in mapped. The file must not shrink while it is
/// mapped (see populate()).
class MappedFile {
public:
    MappedFile() noexcept = default;
    /// Maps fd's file; an empty mapping (false) when it cannot be mapped (empty file, no address space).
    explicit MappedFile(int fd) noexcept
    {
        struct stat st {};
        if (::fstat(fd, &st) != 0 || st.st_size <= 0) return;
        void* p = ::mmap(nullptr, std::size_t(st.st_size), PROT_READ, MAP_SHARED, fd, 0);
        if (p == MAP_FAILED) return;
        m_base = static_cast<const std::byte*>(p);
        m_size = std::size_t(st.st_size);
    }
    MappedFile(const MappedFile&) = delete;
    MappedFile& operator=(const MappedFile&) = delete;
    MappedFile(MappedFile&& o) noexcept : m_base(std::exchange(o.m_base, nullptr)), m_size(std::exchange(o.m_size, 0)) {}
    MappedFile& operator=(MappedFile&& o) noexcept
    {
        if (this != &o) {
            unmap();
            m_base = std::exchange(o.m_base, nullptr);
            m_size = std::exchange(o.m_size, 0);
        }
        return *this;
    }
    ~MappedFile() { unmap(); }

    explicit operator bool() const noexcept { return m_base != nullptr; }
    std::size_t size() const noexcept { return m_size; }
    /// Bytes [offset, offset + n) of the file; the caller checked them against size().
    std::span<const std::byte> bytes(std::uint64_t offset, std::size_t n) const noexcept { return {m_base + offset, n}; }

    /// Maps the pages of `range` (a bytes() span) now, so that whoever reads them next does
    /// not take the page faults. false: the file no longer holds them (it shrank since it was
    /// mapped), where the kernel can tell (MADV_POPULATE_READ, Linux 5.14 on; before it the
    /// pages are touched, and a missing one raises SIGBUS).
    bool populate(std::span<const std::byte> range) const noexcept
    {
        if (range.empty()) return true;
        const std::uintptr_t page = std::uintptr_t(::sysconf(_SC_PAGESIZE));
        const std::uintptr_t first = std::uintptr_t(range.data()) & ~(page - 1);
        const std::uintptr_t end = std::uintptr_t(range.data() + range.size());
#ifdef MADV_POPULATE_READ
        static std::atomic<bool> unsupported{false};
        if (!unsupported.load(std::memory_order_relaxed)) {
            if (::madvise(reinterpret_cast<void*>(first), end - first, MADV_POPULATE_READ) == 0) return true;
            if (errno == EFAULT || errno == ENOMEM) return false;
            unsupported.store(true, std::memory_order_relaxed); // (EINVAL: an older kernel)
        }
#endif
        for (std::uintptr_t p = std::uintptr_t(range.data()); p < end; p = (p & ~(page - 1)) + page)
            (void)*reinterpret_cast<const volatile std::byte*>(p);
        return true;
    }

private:
    void unmap() noexcept
    {
        if (m_base) ::munmap(const_cast<std::byte*>(m_base), m_size);
        m_base = nullptr;
        m_size = 0;
    }

    const std::byte* m_base = nullptr;
    std::size_t m_size = 0;
};

} // namespace vx::storage::posix
