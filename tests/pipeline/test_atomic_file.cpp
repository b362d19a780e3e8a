// AtomicFile and checkOutputs (pipeline/atomic_file.hpp): an output appears whole or not at
// all, its temporary goes away on errors, on the stop signals and with the next run after a
// kill, and no output of a command may be one of its inputs or another output.
#include <doctest/doctest.h>

#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <string>
#include <vector>

#include "pipeline/atomic_file.hpp"
#include "pipeline/error.hpp"
#include "../scratch_dir.hpp"

namespace fs = std::filesystem;
using vx::pipeline::AtomicFile;
using vx::pipeline::checkOutputs;

namespace {

fs::path scratch(const std::string& name)
{
    return vx::test::scratchDir(fs::path("pipeline_scratch") / "atomic_file" / name);
}

std::vector<std::string> entries(const fs::path& dir)
{
    std::vector<std::string> names;
    for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
    std::sort(names.begin(), names.end());
    return names;
}

std::string text(const fs::path& p)
{
    std::ifstream in(p, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
}

/// A pid that existed and no longer does.
pid_t deadPid()
{
    const pid_t child = ::fork();
    if (child == 0) ::_exit(0);
    int status = 0;
    ::waitpid(child, &status, 0);
    return child;
}

std::string inputErrorOf(const std::function<void()>& f)
{
    try {
        f();
    } catch (const vx::InputError& e) {
        return e.what();
    }
    return "(no InputError)";
}

} // namespace

TEST_CASE("An AtomicFile appears at its name only when committed, under a temporary beside it until then")
{
    //! The temporary is ".<name>.tmp-<pid>-<n>" in the target's folder; a failure before commit
    //! (here: the destructor runs first) leaves neither it nor a target.
    const fs::path dir = scratch("commit");
    {
        AtomicFile f(dir / "out.json");
        f.write("{\"a\": 1}\n");
        CHECK(f.temporary().parent_path() == dir);
        CHECK(f.temporary().filename().string().rfind(".out.json.tmp-" + std::to_string(::getpid()) + "-", 0) == 0);
        CHECK(entries(dir) == std::vector<std::string>{f.temporary().filename().string()});
        f.commit();
    }
    CHECK(entries(dir) == std::vector<std::string>{"out.json"});
    CHECK(text(dir / "out.json") == "{\"a\": 1}\n");
    {
        AtomicFile f(dir / "out.json");
        std::fputs("partial", f.stream());
    } // no commit: an error path
    CHECK(entries(dir) == std::vector<std::string>{"out.json"});
    CHECK(text(dir / "out.json") == "{\"a\": 1}\n");
    // The folder is checked before anything is created.
    CHECK(inputErrorOf([&] { AtomicFile f(dir / "missing" / "x.png"); }).find("does not exist") != std::string::npos);
    fs::create_directory(dir / "folder.png");
    CHECK(inputErrorOf([&] { AtomicFile f(dir / "folder.png"); }).find("is a folder") != std::string::npos);
}

TEST_CASE("Temporaries of dead runs beside the target are removed, those of live ones kept")
{
    //! Both forms: ".<name>.tmp-<pid>" (earlier releases, the brick store) and "-<n>" after it.
    const fs::path dir = scratch("stale");
    const pid_t dead = deadPid();
    const std::vector<std::string> stale = {".img.png.tmp-" + std::to_string(dead), ".img.png.tmp-" + std::to_string(dead) + "-0",
                                            ".img.png.tmp-" + std::to_string(dead) + "-17"};
    const std::vector<std::string> kept = {".img.png.tmp-1-0", ".other.png.tmp-" + std::to_string(dead) + "-0",
                                           ".img.png.tmp-" + std::to_string(dead) + "-x"};
    for (const auto& n : stale) std::ofstream(dir / n) << "partial";
    for (const auto& n : kept) std::ofstream(dir / n) << "partial";
    {
        AtomicFile f(dir / "img.png");
        f.write("png");
        f.commit();
    }
    std::vector<std::string> want = kept;
    want.push_back("img.png");
    std::sort(want.begin(), want.end());
    CHECK(entries(dir) == want);
}

TEST_CASE("SIGINT, SIGTERM, SIGHUP and SIGQUIT remove live temporaries, then end the process as the signal would")
{
    //! In a child: a temporary is written, the signal raised. The child must die of that signal
    //! (a shell then sees 128 + signal) and leave nothing in the folder. An ignored signal stays
    //! ignored (the child carries on and commits).
    for (const int sig : {SIGINT, SIGTERM, SIGHUP, SIGQUIT}) {
        CAPTURE(sig);
        struct sigaction now {};
        ::sigaction(sig, nullptr, &now);
        if ((now.sa_flags & SA_SIGINFO) == 0 && now.sa_handler == SIG_IGN) {
            MESSAGE("signal ", sig, " is ignored in this test process (a background job): not checked");
            continue;
        }
        const fs::path dir = scratch("signal_" + std::to_string(sig));
        const pid_t child = ::fork();
        if (child == 0) {
            ::signal(sig, SIG_DFL); // (doctest's crash report handler, which would chain after ours)
            const rlimit noCore{0, 0};
            ::setrlimit(RLIMIT_CORE, &noCore);
            try {
                AtomicFile a(dir / "a.h5");
                AtomicFile b(dir / "b.json");
                a.write("data");
                ::raise(sig);
            } catch (...) {
            }
            ::_exit(3); // not reached when the signal ends the process
        }
        int status = 0;
        REQUIRE(::waitpid(child, &status, 0) == child);
        CHECK(WIFSIGNALED(status));
        CHECK(WTERMSIG(status) == sig);
        CHECK(entries(dir).empty());
    }
    const fs::path dir = scratch("ignored");
    const pid_t child = ::fork();
    if (child == 0) {
        ::signal(SIGHUP, SIG_IGN);
        try {
            AtomicFile a(dir / "a.txt");
            a.write("kept");
            ::raise(SIGHUP);
            a.commit();
        } catch (...) {
            ::_exit(4);
        }
        ::_exit(0);
    }
    int status = 0;
    REQUIRE(::waitpid(child, &status, 0) == child);
    CHECK(WIFEXITED(status));
    CHECK(WEXITSTATUS(status) == 0);
    CHECK(entries(dir) == std::vector<std::string>{"a.txt"});
}

TEST_CASE("checkOutputs refuses an output that is an input, by any name, or another output")
{
    //! Same path, another spelling, a hard link and a symlink to an input; two outputs naming
    //! one file; a referenced input is named with the input that reads it.
    const fs::path dir = scratch("clash");
    std::ofstream(dir / "vol.h5") << "volume";
    std::ofstream(dir / "data.raw") << "raw";
    fs::create_hard_link(dir / "vol.h5", dir / "hard.h5");
    fs::create_symlink(dir / "vol.h5", dir / "soft.h5");
    const std::vector<vx::pipeline::ReadFile> inputs{{(dir / "vol.h5").string(), ""},
                                                    {(dir / "data.raw").string(), "vol.json"}};
    for (const fs::path& out : {dir / "vol.h5", dir / "." / "vol.h5", dir / "hard.h5", dir / "soft.h5"}) {
        CAPTURE(out);
        const std::string m = inputErrorOf([&] { checkOutputs(inputs, {(dir / "ok.png").string(), out.string()}); });
        CHECK(m.find(out.string() + ": refusing to overwrite the input " + (dir / "vol.h5").string()) == 0);
    }
    const std::string m = inputErrorOf([&] { checkOutputs(inputs, {(dir / "data.raw").string()}); });
    CHECK(m.find("refusing to overwrite " + (dir / "data.raw").string() + ", which the input vol.json reads") != std::string::npos);
    const std::string twice =
        inputErrorOf([&] { checkOutputs(inputs, {(dir / "x.png").string(), (dir / "." / "x.png").string()}); });
    CHECK(twice.find("named for two outputs") != std::string::npos);
    CHECK(inputErrorOf([&] { checkOutputs(inputs, {(dir / "none" / "x.png").string()}); }).find("does not exist") != std::string::npos);
    checkOutputs(inputs, {(dir / "x.png").string(), "", (dir / "x.json").string()}); // empty: no such output
    CHECK(entries(dir) == std::vector<std::string>{"data.raw", "hard.h5", "soft.h5", "vol.h5"});
}
