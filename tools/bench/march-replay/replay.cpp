/// @file tools/bench/march-replay/replay.cpp
/// @brief Replays the marchJobs16 calls of one captured frame (capture.patch) on one thread:
///        the 16-lane loop alone, best of N rounds, ns per sample, and a checksum of every
///        job's result so that a variant of the loop can be checked for the same output.
///        Built by ./build against a kernel source (stages/dvr_packet_avx512.cpp or a copy).
#include "stages/dvr_packet.hpp"

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <memory>
#include <vector>

using namespace vx;

namespace {

struct Call {
    stages::PacketJobs jobs;
    hd::SegmentGrid<float> grid;
    hd::BrickView view;
    float stopT;
    hd::MacroCells cells;
    int prefetch;
};

} // namespace

int main(int argc, char** argv)
{
    if (argc < 2) {
        std::fprintf(stderr, "usage: %s CAPTURE [ROUNDS]   (NOCELLS=1: no macrocell skipping, NOREACH=1: cell by cell, NOPREFETCH=1)\n", argv[0]);
        return 2;
    }
    std::FILE* f = std::fopen(argv[1], "rb");
    if (!f) {
        std::fprintf(stderr, "%s: cannot open\n", argv[1]);
        return 1;
    }
    const int rounds = argc > 2 ? std::atoi(argv[2]) : 10;
    std::vector<float> tfPairs;
    hd::TfTable tf{};
    std::map<const void*, std::vector<float>> bricks;
    std::map<const void*, std::vector<unsigned char>> flags;
    std::vector<std::unique_ptr<Call>> calls;
    const auto get = [&](void* p, std::size_t n) {
        if (std::fread(p, 1, n, f) != n) {
            std::fprintf(stderr, "%s: truncated\n", argv[1]);
            std::exit(1);
        }
    };
    int tag;
    while (std::fread(&tag, 4, 1, f) == 1) {
        if (tag == 1) {
            get(&tf.size, 4), get(&tf.lo, 4), get(&tf.scale, 4);
            tfPairs.resize(std::size_t(tf.size) * 8 + 64);
            get(tfPairs.data(), std::size_t(tf.size) * 32);
        } else if (tag == 2 || tag == 3) {
            const void* key;
            long n;
            get(&key, 8), get(&n, 8);
            if (tag == 2) {
                auto& v = bricks[key];
                v.resize(std::size_t(n) + 64);
                get(v.data(), std::size_t(n) * 4);
            } else {
                auto& v = flags[key];
                v.resize(std::size_t(n));
                get(v.data(), std::size_t(n));
            }
        } else if (tag == 4) {
            auto c = std::make_unique<Call>();
            get(&c->jobs, sizeof c->jobs), get(&c->grid, sizeof c->grid), get(&c->view, sizeof c->view);
            get(&c->stopT, 4), get(&c->cells, sizeof c->cells), get(&c->prefetch, 4);
            c->view.data = bricks.at(c->view.data).data();
            if (c->cells.empty) {
                const std::vector<unsigned char>& v = flags.at(c->cells.empty);
                const std::size_t n = std::size_t(c->cells.nx) * std::size_t(c->cells.ny) * std::size_t(c->cells.nz);
                c->cells.empty = std::getenv("NOCELLS") ? nullptr : v.data();
                c->cells.reach = c->cells.empty && v.size() == 2 * n && !std::getenv("NOREACH") ? v.data() + n : nullptr;
            }
            if (std::getenv("NOPREFETCH")) c->prefetch = 0;
            calls.push_back(std::move(c));
        } else {
            std::fprintf(stderr, "%s: bad record %d\n", argv[1], tag);
            return 1;
        }
    }
    // The product's table is 64-byte aligned (aligned 256-bit loads).
    const std::size_t tableBytes = (tfPairs.size() * 4 + 63) / 64 * 64;
    float* table = static_cast<float*>(std::aligned_alloc(64, tableBytes));
    std::memcpy(table, tfPairs.data(), tfPairs.size() * 4);
    auto work = std::make_unique<stages::PacketJobs>();
    double best = 1e30, check = 0;
    long samples = 0;
    for (int r = 0; r < rounds; ++r) {
        double t = 0;
        samples = 0, check = 0;
        for (const auto& c : calls) {
            std::memcpy(static_cast<void*>(work.get()), &c->jobs, sizeof c->jobs);
            const auto t0 = std::chrono::steady_clock::now();
            samples += stages::marchJobs16(*work, c->grid, c->view, tf, table, c->stopT, c->cells, c->prefetch != 0);
            t += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
            for (int j = 0; j < work->count; ++j)
                check += work->acc[0][j] + 2 * work->acc[3][j] + work->next[j] * 1e-6 + work->stopped[j] * 1e-7;
        }
        best = t < best ? t : best;
    }
    std::printf("%s: %zu calls, %ld samples, best %.2f ms, %.2f ns/sample, check %.9g\n", argv[1], calls.size(), samples,
                best * 1e3, best * 1e9 / double(samples), check);
    std::free(table);
}
