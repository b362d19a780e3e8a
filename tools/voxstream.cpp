// voxstream: the command-line driver. Thin: parses, dispatches to a subcommand, and turns
// exceptions into one line on stderr and an exit status (2: bad input, 1: other failure).
#include <malloc.h>

#include <cstdio>
#include <iostream>
#include <map>
#include <string>
#include <vector>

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

/// The one place a failed command is reported (STYLE habit 10): one line on stderr and the exit
/// status (2: bad input, 1: other failure). With many ranks the line carries the rank and the
/// job ends together: bad input, which every rank meets alike, is said once by rank 0; any
/// other failure by the rank that met it, which then aborts the job.
int report(const std::string& command, const std::string& message, bool input)
{
    const int code = input ? 2 : 1;
    const std::string who = command.empty() ? std::string("voxstream") : "voxstream " + command;
    vx::pipeline::Transport* t = vx::pipeline::processTransportIfMade();
    if (!t || t->size() == 1) {
        std::cerr << who << (input ? ": error: " : ": failed: ") << oneLine(message) << "\n";
        return code;
    }
    const int rank = t->rank();
    const auto line = [&] {
        std::fprintf(stderr, "%s: error (rank %d): %s\n", who.c_str(), rank, oneLine(message).c_str());
        std::fflush(stderr);
    };
    if (input) {
        if (rank == 0) line();
        if (vx::pipeline::agreeToExit(*t, 5.0)) return code;
        if (rank != 0) line(); // only some ranks failed: rank 0 may not have spoken
    } else {
        line();
    }
    vx::pipeline::abortJob(*t, code); // MPI_Abort: every rank ends within seconds
    return code;
}

/// What a command line that CLI11 refused says: CLI11's message, but for a missing or unknown
/// command, where CLI11 says "A subcommand is required" for both; those list the commands.
std::string parseErrorMessage(CLI::App& app, const std::string& command, const CLI::ParseError& e, int argc, char** argv)
{
    if (!command.empty()) return std::string(e.what()) + " (see voxstream " + command + " --help)";
    std::string names;
    for (const CLI::App* sub : app.get_subcommands([](const CLI::App*) { return true; }))
        names += (names.empty() ? "" : ", ") + sub->get_name();
    if (argc > 1 && argv[1][0] != '-') return "unknown command '" + vx::printableText(argv[1]) + "'; the commands: " + names;
    if (argc > 1) return std::string(e.what()) + " (see --help)";
    return "a command is required: " + names + " (see --help)";
}

std::vector<std::string>& heldNotes()
{
    static std::vector<std::string> notes;
    return notes;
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

namespace vx::cli {

void note(const std::string& command, const std::string& text)
{
    heldNotes().push_back("voxstream " + command + ": note: " + oneLine(text));
}

void printNotes()
{
    for (const std::string& n : heldNotes()) std::fprintf(stderr, "%s\n", n.c_str());
    heldNotes().clear();
}

} // namespace vx::cli

int main(int argc, char** argv)
{
    // Chunk- and brick-sized blocks (about 1 MiB) come and go for every chunk decoded and
    // every brick assembled. glibc's defaults hand such blocks back to the kernel and fault
    // them in again page by page next time, which costs as much as decoding (page faults are
    // slow in VMs): keep them in the heap. Peak use is still what --memory bounds; only reuse
    // changes. Process-wide, so set here, never in the library. mallopt returns 0 when it
    // refuses: the defaults then stay.
    mallopt(M_MMAP_THRESHOLD, 32 << 20);
    mallopt(M_TRIM_THRESHOLD, 128 << 20);

    // Named here: CLI11 would take argv[0], and usage lines would print the binary's path.
    CLI::App app{"voxstream: an out-of-core volume renderer (ray casting bricks through a streaming MapReduce)", "voxstream"};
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

    // MPI_Finalize (collective) when main returns; the many-rank error path aborts instead.
    struct TransportRelease {
        ~TransportRelease() { vx::pipeline::releaseProcessTransport(); }
    } release;
    try {
        app.parse(argc, argv);
    } catch (const CLI::ParseError& e) {
        if (e.get_exit_code() == 0) return app.exit(e); // --help, --version
        std::string command;
        for (const CLI::App* sub : app.get_subcommands()) command = sub->get_name();
        // Every rank of a launched job parsed the same words and fails alike; one that simply
        // exited could have mpirun end the others before rank 0 said why. So they agree first.
        if (vx::pipeline::detectLauncher().launched) {
            try {
                vx::pipeline::processTransport();
            } catch (const std::exception&) {
                // MPI did not start: each rank reports for itself
            }
        }
        return report(command, parseErrorMessage(app, command, e, argc, argv), true);
    }
    for (auto& [name, run] : runners) {
        if (!app.got_subcommand(name)) continue;
        try {
            const int status = run();
            if (status == 0) vx::cli::printNotes();
            return status;
        } catch (const std::exception& e) {
            return report(name, e.what(), dynamic_cast<const vx::InputError*>(&e) != nullptr);
        }
    }
    return 2;
}
