// voxstream: the command-line driver. Thin: parses, dispatches to a subcommand, and turns
// exceptions into one line on stderr and an exit status (2: bad input, 1: other failure).
#include <cstdio>
#include <iostream>
#include <map>
#include <string>

#include <CLI/CLI.hpp>

#include "gpu/device.hpp"
#include "pipeline/error.hpp"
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
    return 0;
}

} // namespace

int main(int argc, char** argv)
{
    CLI::App app{"voxstream: an out-of-core volume renderer (ray casting bricks through a streaming MapReduce)"};
    app.require_subcommand(1);
    app.set_version_flag("--version", std::string("voxstream ") + VOXSTREAM_VERSION);
    std::map<std::string, vx::cli::Runner> runners;
    runners["make"] = vx::cli::addMake(app);
    runners["info"] = vx::cli::addInfo(app);
    runners["render"] = vx::cli::addRender(app);
    runners["brick"] = vx::cli::addBrick(app);
    app.add_subcommand("version", "Print the build configuration and the CUDA devices this process sees");
    runners["version"] = versionCommand;

    try {
        app.parse(argc, argv);
    } catch (const CLI::ParseError& e) {
        if (e.get_exit_code() == 0) return app.exit(e); // --help, --version
        std::cerr << "voxstream: error: " << oneLine(e.what()) << " (see --help)\n";
        return 2;
    }
    for (auto& [name, run] : runners) {
        if (!app.got_subcommand(name)) continue;
        try {
            return run();
        } catch (const vx::InputError& e) {
            std::cerr << "voxstream " << name << ": error: " << oneLine(e.what()) << "\n";
            return 2;
        } catch (const std::exception& e) {
            std::cerr << "voxstream " << name << ": failed: " << oneLine(e.what()) << "\n";
            return 1;
        }
    }
    return 2;
}
