#include "pipeline/launch.hpp"

#include <algorithm>
#include <cstdlib>

#include "pipeline/error.hpp"
#if defined(VX_HAVE_MPI)
#  include <mpi.h>
#  include "pipeline/mpi_transport.hpp"
#endif

namespace vx::pipeline {
namespace {

std::unique_ptr<Transport> g_transport;
LaunchInfo g_launch;

const char* env(const char* name)
{
    const char* v = std::getenv(name);
    return v && *v ? v : nullptr;
}

} // namespace

LaunchInfo detectLauncher()
{
    LaunchInfo info;
    for (const char* name : {"OMPI_COMM_WORLD_SIZE", "PMI_RANK", "PMI_SIZE", "PMIX_RANK"})
        if (env(name)) {
            info = {true, name};
            break;
        }
    if (!info.launched && env("SLURM_PROCID")) {
        const char* n = env("SLURM_NTASKS");
        if (n && std::atoi(n) > 1) info = {true, "SLURM_PROCID"};
    }
    for (const char* name : {"OMPI_COMM_WORLD_LOCAL_RANK", "MPI_LOCALRANKID", "SLURM_LOCALID", "PMIX_LOCAL_RANK"})
        if (const char* v = env(name)) {
            info.localRank = std::max(0, std::atoi(v));
            break;
        }
    return info;
}

bool builtWithMpi() noexcept
{
#if defined(VX_HAVE_MPI)
    return true;
#else
    return false;
#endif
}

Transport& processTransport(const TransportOptions& options)
{
    if (g_transport) return *g_transport;
    g_launch = detectLauncher();
#if defined(VX_HAVE_MPI)
    if (g_launch.launched) {
        MpiTransport::Options mpi;
        mpi.peerTimeoutS = options.peerTimeoutS;
        g_transport = std::make_unique<MpiTransport>(mpi);
        return *g_transport;
    }
#endif
    (void)options;
    g_transport = std::make_unique<LocalTransport>();
    return *g_transport;
}

Transport* processTransportIfMade() noexcept { return g_transport.get(); }

std::string describeTransport(const Transport* t)
{
    const LaunchInfo launch = t ? g_launch : detectLauncher();
#if defined(VX_HAVE_MPI)
    if (const auto* m = dynamic_cast<const MpiTransport*>(t)) {
        char version[MPI_MAX_LIBRARY_VERSION_STRING] = {};
        int len = 0;
        MPI_Get_library_version(version, &len); // allowed before/after init, any thread
        std::string v(version, std::size_t(len));
        if (const auto nl = v.find_first_of("\n,"); nl != std::string::npos) v.resize(nl);
        return "mpi (rank " + std::to_string(m->rank()) + " of " + std::to_string(m->size()) + ", " + v +
               ", MPI_THREAD_FUNNELED, launcher " + launch.launcher + ")";
    }
#endif
    if (!launch.launched) return "local (no launcher)";
    if (!builtWithMpi()) return "local (built without MPI; launcher seen: " + launch.launcher + ")";
    return "local (launcher seen: " + launch.launcher + ", transport not made)";
}

void releaseProcessTransport() noexcept
{
    try {
        g_transport.reset();
    } catch (...) {
    }
}

bool agreeToExit(Transport& t, double timeoutS) noexcept
{
#if defined(VX_HAVE_MPI)
    if (auto* m = dynamic_cast<MpiTransport*>(&t)) return m->agreeToExit(timeoutS);
#endif
    (void)t;
    (void)timeoutS;
    return true;
}

void abortJob(Transport& t, int code) noexcept
{
#if defined(VX_HAVE_MPI)
    if (auto* m = dynamic_cast<MpiTransport*>(&t)) m->abort(code);
#endif
    (void)t;
    (void)code;
}

} // namespace vx::pipeline
