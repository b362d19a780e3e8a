// voxstream: the command-line driver. Thin: parses, dispatches to a subcommand, and turns
// exceptions into one line on stderr and an exit status (2: bad input, 1: other failure).
#include <malloc.h>

#include <cstdio>
#include <iostream>
#include <map>
#include <string>

#include <CLI/CLI.hpp>

#include "gpu/device.hpp"
#include "pipeline/error.hpp"
#include "pipeline/launch.hpp"
#include "tools/cli.hpp"

namespace {

std::string oneLine(std::string s)
{
    for (char& c : s)
        if (c == '\n' || c == '\r') c = ' ';
    while (!s.empty() && s.back() == ' ') s.pop_back();
    return s;
}

int versionCommand()
{
    std::cout << "voxstream " << VOXSTREAM_VERSION << "\n";
    std::cout << "cuda backend: " << (vx::gpu::builtWithCuda() ? "built" : "not built") << "\n";
    std::string why;
    const auto devices = vx::gpu::cudaDevices(&why);
    if (devices.empty()) std::cout << "cuda devices: none (" << why << ")\n";
    for (const auto& d : devices)
        std::cout << "cuda device " << d.index << ": " << d.name << ", sm_" << d.major << d.minor << ", "
                  << d.totalBytes / (1 << 20) << " MiB (" << d.freeBytes / (1 << 20) << " MiB free)\n";
    // Without a launcher this only reads the environment: MPI is not initialized.
    vx::pipeline::Transport* t = vx::pipeline::detectLauncher().launched ? &vx::pipeline::processTransport() : nullptr;
    std::cout << "mpi transport: " << (vx::pipeline::builtWithMpi() ? "built" : "not built") << "\n";
    std::cout << "transport: " << vx::pipeline::describeTransport(t) << "\n";
    return 0;
}

} // namespace

int main(int argc, char** argv)
{
    // Chunk- and brick-sized blocks (about 1 MiB) come and go for every chunk decoded and
    // every brick assembled. glibc's defaults hand such blocks back to the kernel and fault
    // them in again page by page next time, which costs as much as decoding (page faults are
    // slow in VMs): keep them in the heap. Peak use is still what --memory bounds; only reuse
    // changes (bricking a 512^3 f32 input went from 185 to 258 MB/s). Process-wide, so set
    // here, never in the library. mallopt returns 0 when it refuses: the defaults then stay.
    mallopt(M_MMAP_THRESHOLD, 32 << 20);
    mallopt(M_TRIM_THRESHOLD, 128 << 20);

    CLI::App app{"voxstream: an out-of-core volume renderer (ray casting bricks through a streaming MapReduce)"};
    app.require_subcommand(1);
    app.set_version_flag("--version", std::string("voxstream ") + VOXSTREAM_VERSION);
    std::map<std::string, vx::cli::Runner> runners;
    runners["make"] = vx::cli::addMake(app);
    runners["info"] = vx::cli::addInfo(app);
    runners["render"] = vx::cli::addRender(app);
    runners["brick"] = vx::cli::addBrick(app);
    runners["profile"] = vx::cli::addProfile(app);
    runners["compare"] = vx::cli::addCompare(app);
    app.add_subcommand("version", "Print the build configuration and the CUDA devices this process sees");
    runners["version"] = versionCommand;

    try {
        app.parse(argc, argv);
    } catch (const CLI::ParseError& e) {
        if (e.get_exit_code() == 0) return app.exit(e); // --help, --version
        std::cerr << "voxstream: error: " << oneLine(e.what()) << " (see --help)\n";
        return 2;
    }
    // MPI_Finalize (collective) when main returns; the many-rank error path aborts instead.
    struct TransportRelease {
        ~TransportRelease() { vx::pipeline::releaseProcessTransport(); }
    } release;
    for (auto& [name, run] : runners) {
        if (!app.got_subcommand(name)) continue;
        try {
            return run();
        } catch (const std::exception& e) {
            const bool input = dynamic_cast<const vx::InputError*>(&e) != nullptr;
            const int code = input ? 2 : 1;
            vx::pipeline::Transport* t = vx::pipeline::processTransportIfMade();
            if (!t || t->size() == 1) {
                std::cerr << "voxstream " << name << (input ? ": error: " : ": failed: ") << oneLine(e.what()) << "\n";
                return code;
            }
            // Many ranks (STYLE habit 10): this one place logs with the rank and ends the job.
            const int rank = t->rank();
            const auto report = [&] {
                std::fprintf(stderr, "voxstream %s: error (rank %d): %s\n", name.c_str(), rank, oneLine(e.what()).c_str());
                std::fflush(stderr);
            };
            if (input) {
                // Bad input fails alike on every rank: rank 0 reports it and all exit together.
                if (rank == 0) report();
                if (vx::pipeline::agreeToExit(*t, 5.0)) return code;
                if (rank != 0) report(); // only some ranks failed: rank 0 may not have spoken
            } else {
                report();
            }
            vx::pipeline::abortJob(*t, code); // MPI_Abort: every rank ends within seconds
            return code;
        }
    }
    return 2;
}
