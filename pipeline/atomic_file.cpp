// AtomicFile, the registry of live temporaries its signal handlers clean up, the sweep of dead
// runs' temporaries, and checkOutputs (pipeline/atomic_file.hpp).
#include "pipeline/atomic_file.hpp"

#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstring>
#include <mutex>
#include <optional>
#include <string>
#include <utility>

#include "pipeline/error.hpp"

namespace vx::pipeline {

namespace fs = std::filesystem;

namespace {

std::string errnoText(int err)
{
    return std::strerror(err);
}

/// Folder errors are the user's (a wrong output path); anything after that is an I/O failure.
bool isPermissionError(int err)
{
    return err == EACCES || err == EPERM || err == EROFS;
}

fs::path folderOf(const fs::path& target)
{
    return target.has_parent_path() ? target.parent_path() : fs::path(".");
}

// ---- live temporaries, for the signal handlers ----
//
// A fixed table, so that the handlers touch no allocator and no lock. A slot holds a path while
// its state is kLive. Writers bump `generation` before they write a path into a slot; the
// handler copies a live slot's path and unlinks the copy only if the generation and state are
// the same afterwards, so a slot reused meanwhile is never read half-written.

constexpr std::size_t kSlots = 64;
constexpr std::size_t kPathBytes = 4096;
enum : int { kFree = 0, kWriting = 1, kLive = 2 };

struct Slot {
    std::atomic<std::uint64_t> generation{0};
    std::atomic<int> state{kFree};
    char path[kPathBytes];
};
Slot g_slots[kSlots];
static_assert(std::atomic<int>::is_always_lock_free && std::atomic<std::uint64_t>::is_always_lock_free,
              "the signal handlers read these");

constexpr std::array<int, 4> kSignals{SIGINT, SIGTERM, SIGHUP, SIGQUIT};
struct sigaction g_previous[kSignals.size()];
char g_messages[kSignals.size()][80]; ///< "voxstream: interrupted by SIGINT; ...\n", built at install
std::size_t g_messageLengths[kSignals.size()];

/// Unlinks every live temporary; true when there was one. Async-signal-safe.
bool unlinkLiveTemporaries() noexcept
{
    bool any = false;
    for (Slot& s : g_slots) {
        const std::uint64_t generation = s.generation.load(std::memory_order_seq_cst);
        if (s.state.load(std::memory_order_acquire) != kLive) continue;
        char copy[kPathBytes];
        std::memcpy(copy, s.path, kPathBytes);
        copy[kPathBytes - 1] = '\0';
        std::atomic_thread_fence(std::memory_order_acquire);
        if (s.generation.load(std::memory_order_seq_cst) != generation || s.state.load(std::memory_order_acquire) != kLive) continue;
        ::unlink(copy); // (fails harmlessly for a temporary just renamed into place)
        any = true;
    }
    return any;
}

extern "C" void onStopSignal(int sig, siginfo_t* info, void* context)
{
    const int savedErrno = errno;
    const bool removed = unlinkLiveTemporaries();
    std::size_t i = 0;
    while (i < kSignals.size() && kSignals[i] != sig) ++i;
    if (i == kSignals.size()) return; // not one of ours (never installed for others)
    if (removed) {
        // Best effort: stderr may be closed, and nothing can be done about it here.
        [[maybe_unused]] const ssize_t n = ::write(STDERR_FILENO, g_messages[i], g_messageLengths[i]);
    }
    const struct sigaction& previous = g_previous[i];
    if ((previous.sa_flags & SA_SIGINFO) != 0 && previous.sa_sigaction != nullptr) {
        errno = savedErrno;
        previous.sa_sigaction(sig, info, context);
        return;
    }
    if (previous.sa_handler != SIG_DFL && previous.sa_handler != SIG_IGN) {
        errno = savedErrno;
        previous.sa_handler(sig);
        return;
    }
    // The default action, as if we had never been here: the signal is blocked while this runs,
    // so the raise is delivered (and ends the process) when the handler returns.
    ::sigaction(sig, &previous, nullptr);
    ::raise(sig);
    errno = savedErrno;
}

/// Installs the handler for each stop signal where it is not installed (again: a test harness
/// or a library may have put its own back since), chaining to what is there; an ignored signal
/// stays ignored. Runs whenever an AtomicFile is made, under a mutex.
void installHandlers()
{
    static std::mutex mutex;
    std::lock_guard lock(mutex);
    for (std::size_t i = 0; i < kSignals.size(); ++i) {
        if (g_messageLengths[i] == 0) {
            const char* name = kSignals[i] == SIGINT    ? "SIGINT"
                               : kSignals[i] == SIGTERM ? "SIGTERM"
                               : kSignals[i] == SIGHUP  ? "SIGHUP"
                                                        : "SIGQUIT";
            const int n = std::snprintf(g_messages[i], sizeof g_messages[i],
                                        "voxstream: interrupted by %s; unfinished outputs removed\n", name);
            g_messageLengths[i] = n > 0 ? std::size_t(n) : 0;
        }
        struct sigaction current {};
        ::sigaction(kSignals[i], nullptr, &current); // fails only for an invalid signal number
        const bool info = (current.sa_flags & SA_SIGINFO) != 0;
        if (info && current.sa_sigaction == onStopSignal) continue;   // ours already
        if (!info && current.sa_handler == SIG_IGN) continue;         // ignored on purpose (nohup)
        g_previous[i] = current; // before ours is in place: only ours reads it
        struct sigaction sa {};
        sa.sa_sigaction = onStopSignal;
        sigemptyset(&sa.sa_mask);
        for (int s : kSignals) sigaddset(&sa.sa_mask, s); // one cleanup at a time
        sa.sa_flags = SA_SIGINFO | SA_RESTART;
        ::sigaction(kSignals[i], &sa, nullptr);
    }
}

/// -1 when the table is full or the path too long: the temporary then still goes away on
/// errors and by the next run's sweep, only not on a signal.
int registerTemporary(const std::string& path) noexcept
{
    if (path.size() >= kPathBytes) return -1;
    for (std::size_t i = 0; i < kSlots; ++i) {
        Slot& s = g_slots[i];
        int expected = kFree;
        if (!s.state.compare_exchange_strong(expected, kWriting, std::memory_order_acq_rel)) continue;
        s.generation.fetch_add(1, std::memory_order_seq_cst);
        std::memcpy(s.path, path.c_str(), path.size() + 1);
        s.state.store(kLive, std::memory_order_release);
        return int(i);
    }
    return -1;
}

void unregisterTemporary(int slot) noexcept
{
    if (slot >= 0) g_slots[slot].state.store(kFree, std::memory_order_release);
}

std::optional<std::pair<dev_t, ino_t>> identityOf(const fs::path& p)
{
    struct stat st {};
    if (::stat(p.c_str(), &st) != 0) return std::nullopt;
    return std::pair{st.st_dev, st.st_ino};
}

/// The path with symlinks resolved as far as it exists (lexically normalized beyond).
fs::path resolved(const fs::path& p)
{
    std::error_code ec;
    fs::path r = fs::weakly_canonical(p, ec);
    return ec ? fs::absolute(p, ec).lexically_normal() : r;
}

void checkFolder(const std::string& output, const fs::path& target)
{
    const fs::path dir = folderOf(target);
    std::error_code ec;
    const fs::file_status status = fs::status(dir, ec);
    if (!fs::exists(status)) throw InputError(output + ": folder " + dir.string() + " does not exist");
    if (!fs::is_directory(status)) throw InputError(output + ": " + dir.string() + " is not a folder");
    if (::access(dir.c_str(), W_OK | X_OK) != 0)
        throw InputError(output + ": folder " + dir.string() + " is not writable (" + errnoText(errno) + ")");
}

} // namespace

// ---------------------------------------------------------------------------------------------

AtomicFile::AtomicFile(fs::path target) : m_target(std::move(target))
{
    const std::string label = m_target.string();
    if (label.empty()) throw InputError("no output file named");
    if (!m_target.has_filename()) throw InputError(label + ": names a folder, need a file name");
    checkFolder(label, m_target);
    std::error_code ec;
    if (fs::is_directory(m_target, ec)) throw InputError(label + ": is a folder");
    removeStaleTemporaries(m_target);
    installHandlers();

    static std::atomic<unsigned> counter{0};
    std::string name = "."; // piecewise: GCC 12 at -O3 warns falsely (-Wrestrict) on "." + std::string&&
    name += m_target.filename().string();
    name += ".tmp-";
    name += std::to_string(::getpid());
    name += "-";
    name += std::to_string(counter.fetch_add(1));
    m_temp = m_target.parent_path() / name;
    // Registered before it exists: a signal between the two unlinks a name not yet there.
    m_slot = registerTemporary(m_temp.string());
    m_fd = ::open(m_temp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (m_fd < 0) {
        const int err = errno;
        unregisterTemporary(m_slot);
        if (isPermissionError(err))
            throw InputError(label + ": folder " + folderOf(m_target).string() + " is not writable: " + errnoText(err));
        throw Error(label + ": cannot create " + m_temp.string() + ": " + errnoText(err));
    }
}

AtomicFile::~AtomicFile()
{
    // Nothrow cleanup: the results are deliberately ignored, there is nothing left to do.
    if (m_stream != nullptr) {
        std::fclose(m_stream);
    } else if (m_fd >= 0) {
        ::close(m_fd);
    }
    if (!m_committed) ::unlink(m_temp.c_str());
    unregisterTemporary(m_slot);
}

std::FILE* AtomicFile::stream()
{
    if (m_stream == nullptr) {
        VX_CHECK(m_fd >= 0 && !m_committed);
        m_stream = ::fdopen(m_fd, "wb");
        if (m_stream == nullptr) throw Error(m_target.string() + ": cannot write: " + errnoText(errno));
    }
    return m_stream;
}

void AtomicFile::write(const void* data, std::size_t size)
{
    VX_CHECK(m_fd >= 0 && !m_committed);
    if (size == 0) return;
    if (m_stream != nullptr) {
        if (std::fwrite(data, 1, size, m_stream) != size)
            throw Error(m_target.string() + ": cannot write: " + errnoText(errno));
        return;
    }
    const auto* p = static_cast<const char*>(data);
    while (size > 0) {
        const ssize_t n = ::write(m_fd, p, size);
        if (n < 0 && errno == EINTR) continue;
        if (n <= 0) throw Error(m_target.string() + ": cannot write: " + errnoText(n < 0 ? errno : EIO));
        p += n;
        size -= std::size_t(n);
    }
}

void AtomicFile::commit()
{
    VX_CHECK(m_fd >= 0 && !m_committed);
    const std::string label = m_target.string();
    if (m_stream != nullptr && (std::fflush(m_stream) != 0 || std::ferror(m_stream)))
        throw Error(label + ": cannot write: " + errnoText(errno));
    // The data on the disk before the name points at it. (EINVAL: a file system that cannot
    // sync, such as some FUSE mounts; the rename still publishes a whole file.)
    if (::fsync(m_fd) != 0 && errno != EINVAL) throw Error(label + ": cannot write: " + errnoText(errno));
    const int closed = m_stream != nullptr ? std::fclose(std::exchange(m_stream, nullptr)) : ::close(m_fd);
    m_fd = -1;
    if (closed != 0) throw Error(label + ": cannot write: " + errnoText(errno));
    if (std::rename(m_temp.c_str(), m_target.c_str()) != 0) {
        const int err = errno;
        if (err == EISDIR || err == ENOTEMPTY || err == EEXIST) throw InputError(label + ": is a folder");
        if (isPermissionError(err)) throw InputError(label + ": cannot replace: " + errnoText(err));
        throw Error(label + ": cannot move " + m_temp.string() + " into place: " + errnoText(err));
    }
    m_committed = true;
    unregisterTemporary(std::exchange(m_slot, -1));
    // The rename itself durable; best effort (a folder that cannot be opened or synced still
    // holds the file).
    const int dir = ::open(folderOf(m_target).c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dir >= 0) {
        ::fsync(dir);
        ::close(dir);
    }
}

void commitAll(const std::vector<AtomicFile*>& files)
{
    for (AtomicFile* f : files)
        if (f != nullptr) f->commit();
}

void removeStaleTemporaries(const fs::path& target) noexcept
{
    try {
        std::string prefix = ".";
        prefix += target.filename().string();
        prefix += ".tmp-";
        std::error_code ec;
        for (const fs::directory_entry& entry : fs::directory_iterator(folderOf(target), ec)) {
            const std::string name = entry.path().filename().string();
            if (name.size() <= prefix.size() || name.compare(0, prefix.size(), prefix) != 0) continue;
            // "<pid>" (earlier releases) or "<pid>-<n>"
            const std::string rest = name.substr(prefix.size());
            const std::size_t dash = rest.find('-');
            const std::string digits = rest.substr(0, dash);
            const std::string counter = dash == std::string::npos ? std::string("0") : rest.substr(dash + 1);
            const auto allDigits = [](const std::string& s) {
                return !s.empty() && s.size() <= 9 && s.find_first_not_of("0123456789") == std::string::npos;
            };
            if (!allDigits(digits) || !allDigits(counter)) continue;
            const long pid = std::stol(digits);
            if (pid <= 0 || pid == long(::getpid())) continue;
            if (::kill(pid_t(pid), 0) != 0 && errno == ESRCH) {
                std::error_code rm;
                fs::remove(entry.path(), rm); // another run may be removing it too
            }
        }
    } catch (...) {
        // best effort: a folder that cannot be listed keeps its leftovers
    }
}

void checkOutputs(const std::vector<ReadFile>& inputs, const std::vector<std::string>& outputs)
{
    struct Known {
        std::string name;
        fs::path path;
        std::optional<std::pair<dev_t, ino_t>> id;
        const ReadFile* read = nullptr;
    };
    std::vector<Known> in;
    for (const ReadFile& r : inputs)
        if (!r.path.empty()) in.push_back({r.path, resolved(r.path), identityOf(r.path), &r});
    std::vector<Known> out;
    for (const std::string& o : outputs) {
        if (o.empty()) continue;
        const fs::path target(o);
        if (!target.has_filename()) throw InputError(o + ": names a folder, need a file name");
        checkFolder(o, target);
        std::error_code ec;
        if (fs::is_directory(target, ec)) throw InputError(o + ": is a folder");
        const Known k{o, resolved(target), identityOf(target), nullptr};
        const auto same = [&](const Known& other) { return (k.id && other.id && *k.id == *other.id) || k.path == other.path; };
        for (const Known& i : in) {
            if (!same(i)) continue;
            const ReadFile& r = *i.read;
            throw InputError(o + ": refusing to overwrite " +
                             (r.via.empty() ? "the input " + r.path : r.path + ", which the input " + r.via + " reads"));
        }
        for (const Known& earlier : out)
            if (same(earlier)) throw InputError(o + ": named for two outputs (also as " + earlier.name + ")");
        out.push_back(k);
    }
}

} // namespace vx::pipeline
