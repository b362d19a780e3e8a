// Opening input files, small whole-file reads, the descriptor stream buffer, and MappedFile
// with the SIGBUS handler that keeps a shrinking mapped file from killing the process
// (storage/posix_file.hpp).
#include "storage/posix_file.hpp"

#include <fcntl.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/stat.h>

#include <array>
#include <atomic>
#include <mutex>

namespace vx::storage::posix {

namespace fs = std::filesystem;

InputFile openInput(const fs::path& path, const std::string& suffix)
{
    const std::string what = path.string();
    InputFile in;
    in.fd = Fd(::open(path.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC));
    if (in.fd.get() < 0) {
        if (errno == ENOENT) throw InputError(what + ": no such file" + suffix);
        throw InputError(what + ": cannot open (" + errnoText() + ")" + suffix);
    }
    struct stat st {};
    if (::fstat(in.fd.get(), &st) != 0) throw Error(what + ": stat failed: " + errnoText());
    if (S_ISDIR(st.st_mode)) throw InputError(what + ": is a folder, not a regular file" + suffix);
    if (!S_ISREG(st.st_mode)) {
        const char* kind = S_ISFIFO(st.st_mode) ? " (a FIFO)" : S_ISSOCK(st.st_mode) ? " (a socket)"
                           : S_ISCHR(st.st_mode) || S_ISBLK(st.st_mode) ? " (a device)" : "";
        throw InputError(what + ": not a regular file" + kind + suffix);
    }
    // Regular files never block; the flag only kept open() from waiting.
    const int flags = ::fcntl(in.fd.get(), F_GETFL);
    if (flags >= 0) ::fcntl(in.fd.get(), F_SETFL, flags & ~O_NONBLOCK); // a failure leaves a flag without effect here
    in.size = static_cast<std::int64_t>(st.st_size);
    return in;
}

std::string readSmallFile(const fs::path& path, std::size_t maxBytes, const std::string& tooLarge)
{
    const InputFile in = openInput(path);
    if (static_cast<std::uint64_t>(in.size) > maxBytes) throw InputError(path.string() + ": " + tooLarge);
    std::string text(static_cast<std::size_t>(in.size), '\0');
    // A file that shrank meanwhile reads short: what it holds now is what gets parsed.
    text.resize(preadSome(in.fd.get(), text.data(), text.size(), 0, path.string()));
    return text;
}

FdStreamBuf::int_type FdStreamBuf::underflow()
{
    if (gptr() < egptr()) return traits_type::to_int_type(*gptr());
    ssize_t n = 0;
    do {
        n = ::pread(m_fd, m_buffer.data(), m_buffer.size(), static_cast<off_t>(m_pos));
    } while (n < 0 && errno == EINTR);
    if (n <= 0) return traits_type::eof();
    m_pos += n;
    setg(m_buffer.data(), m_buffer.data(), m_buffer.data() + n);
    return traits_type::to_int_type(*gptr());
}

FdStreamBuf::pos_type FdStreamBuf::seekoff(off_type off, std::ios_base::seekdir dir, std::ios_base::openmode which)
{
    if (off != 0 || dir != std::ios_base::cur || (which & std::ios_base::in) == 0) return pos_type(off_type(-1));
    return pos_type(off_type(m_pos - (egptr() - gptr())));
}

// ---- MappedFile and its SIGBUS handler ----

namespace {

/// The mappings the handler knows. A fixed table: the handler takes no lock and allocates
/// nothing. base != 0 marks a live entry; size and lost are valid while it is.
struct Mapping {
    std::atomic<int> claimed{0};
    std::atomic<std::uintptr_t> base{0};
    std::atomic<std::size_t> size{0};
    std::atomic<bool> lost{false};
};
constexpr std::size_t kMaxMappings = 256;
std::array<Mapping, kMaxMappings> g_mappings;
struct sigaction g_previousBus;
std::uintptr_t g_pageSize = 4096;

extern "C" void onSigbus(int sig, siginfo_t* info, void* context)
{
    const std::uintptr_t address = reinterpret_cast<std::uintptr_t>(info->si_addr);
    for (Mapping& m : g_mappings) {
        const std::uintptr_t base = m.base.load(std::memory_order_acquire);
        if (base == 0 || address < base || address - base >= m.size.load(std::memory_order_acquire)) continue;
        // Zeros over the page the file lost: the faulting read resumes and completes.
        void* page = reinterpret_cast<void*>(address & ~(g_pageSize - 1));
        if (::mmap(page, g_pageSize, PROT_READ, MAP_PRIVATE | MAP_ANONYMOUS | MAP_FIXED, -1, 0) != MAP_FAILED) {
            m.lost.store(true, std::memory_order_release);
            return;
        }
        break; // cannot repair it: the fault is fatal, as without this handler
    }
    if ((g_previousBus.sa_flags & SA_SIGINFO) != 0 && g_previousBus.sa_sigaction != nullptr) {
        g_previousBus.sa_sigaction(sig, info, context);
        return;
    }
    if (g_previousBus.sa_handler != SIG_DFL && g_previousBus.sa_handler != SIG_IGN) {
        g_previousBus.sa_handler(sig);
        return;
    }
    // Default action: the fault happens again when this returns, now fatal.
    struct sigaction dfl {};
    dfl.sa_handler = SIG_DFL;
    sigemptyset(&dfl.sa_mask);
    ::sigaction(SIGBUS, &dfl, nullptr);
}

void installSigbusHandler()
{
    static std::once_flag once;
    std::call_once(once, [] {
        const long page = ::sysconf(_SC_PAGESIZE);
        if (page > 0) g_pageSize = std::uintptr_t(page);
        ::sigaction(SIGBUS, nullptr, &g_previousBus); // fails only for an invalid signal number
        struct sigaction sa {};
        sa.sa_sigaction = onSigbus;
        sigemptyset(&sa.sa_mask);
        sa.sa_flags = SA_SIGINFO | SA_RESTART;
        ::sigaction(SIGBUS, &sa, nullptr);
    });
}

int claimMapping(const std::byte* base, std::size_t size) noexcept
{
    for (std::size_t i = 0; i < kMaxMappings; ++i) {
        Mapping& m = g_mappings[i];
        int expected = 0;
        if (!m.claimed.compare_exchange_strong(expected, 1, std::memory_order_acq_rel)) continue;
        m.size.store(size, std::memory_order_release);
        m.lost.store(false, std::memory_order_release);
        m.base.store(reinterpret_cast<std::uintptr_t>(base), std::memory_order_release);
        return int(i);
    }
    return -1;
}

} // namespace

MappedFile::MappedFile(int fd) noexcept
{
    struct stat st {};
    if (::fstat(fd, &st) != 0 || st.st_size <= 0) return;
    try {
        installSigbusHandler();
    } catch (...) {
        return; // (call_once reports a failed system call as an exception): no mapping, pread
    }
    void* p = ::mmap(nullptr, std::size_t(st.st_size), PROT_READ, MAP_SHARED, fd, 0);
    if (p == MAP_FAILED) return;
    const int slot = claimMapping(static_cast<const std::byte*>(p), std::size_t(st.st_size));
    if (slot < 0) {
        ::munmap(p, std::size_t(st.st_size)); // unguarded mappings are not handed out
        return;
    }
    m_base = static_cast<const std::byte*>(p);
    m_size = std::size_t(st.st_size);
    m_slot = slot;
}

bool MappedFile::intact() const noexcept
{
    return m_slot < 0 || !g_mappings[std::size_t(m_slot)].lost.load(std::memory_order_acquire);
}

bool MappedFile::populate(std::span<const std::byte> range) const noexcept
{
    if (range.empty()) return true;
    const std::uintptr_t first = std::uintptr_t(range.data()) & ~(g_pageSize - 1);
    const std::uintptr_t end = std::uintptr_t(range.data() + range.size());
#ifdef MADV_POPULATE_READ
    static std::atomic<bool> unsupported{false};
    if (!unsupported.load(std::memory_order_relaxed)) {
        if (::madvise(reinterpret_cast<void*>(first), end - first, MADV_POPULATE_READ) == 0) return intact();
        if (errno == EFAULT || errno == ENOMEM) return false;
        unsupported.store(true, std::memory_order_relaxed); // (EINVAL: a kernel before 5.14)
    }
#endif
    // Touched one by one: a page the file lost is repaired by the SIGBUS handler and noted.
    for (std::uintptr_t p = std::uintptr_t(range.data()); p < end; p = (p & ~(g_pageSize - 1)) + g_pageSize)
        (void)*reinterpret_cast<const volatile std::byte*>(p);
    return intact();
}

void MappedFile::unmap() noexcept
{
    if (m_slot >= 0) {
        Mapping& m = g_mappings[std::size_t(m_slot)];
        m.base.store(0, std::memory_order_release);
        m.claimed.store(0, std::memory_order_release);
        m_slot = -1;
    }
    // Fails only for a range that is not a mapping of ours; nothing to do about it here.
    if (m_base) ::munmap(const_cast<std::byte*>(m_base), m_size);
    m_base = nullptr;
    m_size = 0;
}

} // namespace vx::storage::posix
