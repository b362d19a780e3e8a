/// @file pipeline/launch.hpp
/// @brief Which transport this process uses: MPI when built with it and started by a
///        launcher (mpirun/mpiexec, srun), the in-process queue otherwise. Host compilers only.
///
/// A process not started by a launcher never calls MPI_Init, so one-process runs need no MPI
/// runtime (DESIGN.md). Launchers are recognized by their environment: OMPI_COMM_WORLD_SIZE
/// (Open MPI), PMI_RANK / PMI_SIZE (MPICH's Hydra, Intel MPI), PMIX_RANK (PMIx: Open MPI 5,
/// srun --mpi=pmix), SLURM_PROCID with SLURM_NTASKS > 1 (srun).
#pragma once

#include <memory>
#include <string>

#include "pipeline/transport.hpp"

namespace vx::pipeline {

struct LaunchInfo {
    bool launched = false;
    std::string launcher; ///< the variable that told ("OMPI_COMM_WORLD_SIZE", ...), empty if none
    int localRank = 0;    ///< this process's index among the launcher's processes on its host (one GPU each)
};

/// Reads the environment only; thread-safe, never touches MPI.
LaunchInfo detectLauncher();
bool builtWithMpi() noexcept;

/// What the process transport is made with; only the MPI transport has settings.
struct TransportOptions {
    /// MPI watchdog (MpiTransport::Options::peerTimeoutS): seconds an exchange waits for a
    /// silent peer before it fails; 0: off.
    double peerTimeoutS = 0;
};

/// The process's transport, made on first call with `options`: MpiTransport when built with
/// MPI and launched (this initializes MPI), LocalTransport otherwise. Later calls return the
/// same transport, so the first call must be the one that knows the options (the command's
/// runner; main only when the command line failed to parse). Not thread-safe on first call;
/// call it from main's thread. @throw vx::Error if MPI fails to initialize.
Transport& processTransport(const TransportOptions& options = {});
/// The transport if processTransport() made one, else nullptr (never initializes MPI).
Transport* processTransportIfMade() noexcept;
/// One line for `voxstream version` and the stats: "local (no launcher)", "mpi (rank 0 of 4,
/// Open MPI ..., MPI_THREAD_FUNNELED)", "local (built without MPI; ... launcher ...)".
std::string describeTransport(const Transport* transport);
/// Destroys the process transport (MPI_Finalize: collective). Idempotent.
void releaseProcessTransport() noexcept;

/// Collective exit for an error every rank hits alike (bad input): true when all ranks got
/// here within timeoutS. Local transport: true at once.
bool agreeToExit(Transport& transport, double timeoutS) noexcept;
/// MPI_Abort(MPI_COMM_WORLD, code) when transport is MPI: ends every rank, does not return.
/// Returns (doing nothing) for the local transport.
void abortJob(Transport& transport, int code) noexcept;

} // namespace vx::pipeline
