/// @file pipeline/atomic_file.hpp
/// @brief Files that appear at their name complete or not at all, and the check of a command's
///        outputs against the files it reads. Every file voxstream writes goes through these
///        (images, statistics, traces, volumes, stores, sidecars). Host compilers only.
///
/// An AtomicFile is a temporary ".<name>.tmp-<pid>-<n>" beside its target, created with O_EXCL;
/// commit() syncs it, renames it over the target and syncs the folder. Until then the temporary
/// is removed by the destructor (any error, thrown from anywhere) and by the handlers of SIGINT,
/// SIGTERM, SIGHUP and SIGQUIT that the first AtomicFile installs: they unlink every live
/// temporary (paths built beforehand, so the handler is async-signal-safe), then let the signal
/// end the process as it would have (a handler that was there before is called instead; an
/// ignored signal stays ignored). Temporaries of runs that died without either (SIGKILL, power
/// loss) are removed by the next AtomicFile for the same target: those whose pid is gone.
///
/// Error tier: a missing or unwritable folder, or a target that is a folder, is vx::InputError
/// (the user named it); a failing write, sync or rename is vx::Error naming the target.
/// Thread-safety: an AtomicFile is used by one thread at a time; different ones are independent.
#pragma once

#include <cstddef>
#include <cstdio>
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

namespace vx::pipeline {

class AtomicFile {
public:
    /// Creates the temporary beside target (and removes dead runs' temporaries there).
    /// @throw vx::InputError, vx::Error (see the file comment).
    explicit AtomicFile(std::filesystem::path target);
    AtomicFile(const AtomicFile&) = delete;
    AtomicFile& operator=(const AtomicFile&) = delete;
    /// Unless committed: closes and removes the temporary (failures ignored: nothing to do).
    ~AtomicFile();

    const std::filesystem::path& target() const noexcept { return m_target; }
    /// The temporary's path, for libraries that write a file by name (HDF5).
    const std::filesystem::path& temporary() const noexcept { return m_temp; }
    /// The temporary's write-only descriptor (pwrite, ftruncate); owned by the AtomicFile.
    int fd() const noexcept { return m_fd; }
    /// A stdio stream over fd() (libpng writes to one), made on the first call; commit()
    /// flushes it. @throw vx::Error when fdopen fails.
    std::FILE* stream();
    /// Appends bytes (through stream() once it exists). @throw vx::Error (disk full included).
    void write(const void* data, std::size_t size);
    void write(std::string_view text) { write(text.data(), text.size()); }
    /// Flushes and syncs the temporary, renames it over the target and syncs the folder.
    /// @throw vx::InputError when the target turned out to be a folder or not replaceable,
    ///        vx::Error on I/O failure (the temporary is then removed by the destructor).
    void commit();
    bool committed() const noexcept { return m_committed; }

private:
    std::filesystem::path m_target;
    std::filesystem::path m_temp;
    int m_fd = -1;
    std::FILE* m_stream = nullptr;
    int m_slot = -1; ///< where the signal handlers find the temporary's path (-1: not registered)
    bool m_committed = false;
};

/// Commits each file in turn: outputs written side by side appear together, after the work
/// that made all of them succeeded (a failure before this call leaves none of them).
void commitAll(const std::vector<AtomicFile*>& files);

/// A file a command reads: its path, and the input as named on the command line that refers
/// to it (a sidecar naming its raw file; empty: the file was named there itself).
struct ReadFile {
    std::string path;
    std::string via;
};

/// Checks, before a command does any work, every file it will write: its folder exists and is
/// writable (all outputs, so that none is written when another cannot be), it is not a folder,
/// no two outputs are the same file, and none is a file the command reads (the same path once
/// symlinks are resolved, or the same device and inode: another name, a hard link).
/// Empty entries in outputs are skipped.
/// @throw vx::InputError naming the output and, for a clash, the file it would destroy.
void checkOutputs(const std::vector<ReadFile>& inputs, const std::vector<std::string>& outputs);

/// Removes ".<name>.tmp-<pid>" and ".<name>.tmp-<pid>-<n>" beside target left by processes
/// that no longer exist; a pid that is alive (or not ours to signal) is left alone. Best effort.
void removeStaleTemporaries(const std::filesystem::path& target) noexcept;

} // namespace vx::pipeline
