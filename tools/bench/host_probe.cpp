// The host's own ceilings for out-of-core first frames: memcpy bandwidth and zstd decoding of
// one store-like chunk (a 64^3 f32 block of the 1024^3 Marschner-Lobb volume, zstd level 3)
// on 1..N threads at once. A decode bound measured with every core decoding includes their
// contention; this shows how much (tools/bench/README.md, gpu-ooc-probe).
#include <zstd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <thread>
#include <vector>

#include "storage/synthetic.hpp"

namespace {

double secondsOf(int threads, const auto& body)
{
    const auto t0 = std::chrono::steady_clock::now();
    std::vector<std::thread> pool;
    for (int i = 0; i < threads; ++i) pool.emplace_back(body);
    for (std::thread& t : pool) t.join();
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

} // namespace

int main()
{
    using namespace vx::storage;
    const auto volume = syntheticVolume(SyntheticKind::MarschnerLobb, {1024, 1024, 1024}, 1, DType::F32, {1, 1, 1}, {0, 0, 0});
    std::vector<float> chunk(64 * 64 * 64);
    volume->read({448, 448, 448}, {64, 64, 64}, chunk);
    const std::size_t bytes = chunk.size() * sizeof(float);
    std::vector<char> compressed(ZSTD_compressBound(bytes));
    const std::size_t size = ZSTD_compress(compressed.data(), compressed.size(), chunk.data(), bytes, 3);
    if (ZSTD_isError(size)) {
        std::fprintf(stderr, "host-probe: %s\n", ZSTD_getErrorName(size));
        return 1;
    }
    std::printf("chunk: %zu bytes -> %zu compressed (zstd 3)\n", bytes, size);
    const unsigned most = std::max(1u, std::thread::hardware_concurrency());
    std::printf("{\"threads\": [");
    bool first = true;
    std::vector<unsigned> counts; // 1, 2, 4, 8, 12, ... and every core
    for (unsigned n = 1; n < most; n = n < 4 ? n * 2 : n + 4) counts.push_back(n);
    counts.push_back(most);
    for (const unsigned n : counts) {
        constexpr std::size_t kCopyBytes = std::size_t(8) << 20; // one brick, beyond L2
        constexpr int kCopies = 40, kDecodes = 200;
        const double copy = secondsOf(int(n), [] {
            std::vector<char> a(kCopyBytes, 1), b(kCopyBytes, 2);
            for (int r = 0; r < kCopies; ++r) {
                std::memcpy(b.data(), a.data(), kCopyBytes);
                a[std::size_t(r)] = b[kCopyBytes - 1 - std::size_t(r)]; // keeps the copies
            }
        });
        const double decode = secondsOf(int(n), [&] {
            std::vector<char> out(bytes);
            ZSTD_DCtx* d = ZSTD_createDCtx();
            for (int r = 0; r < kDecodes; ++r) ZSTD_decompressDCtx(d, out.data(), bytes, compressed.data(), size);
            ZSTD_freeDCtx(d);
        });
        std::printf("%s{\"n\": %u, \"memcpy_gb_per_s\": %.1f, \"zstd_decode_gb_per_s\": %.2f, \"ms_per_chunk\": %.3f}", first ? "" : ", ", n,
                    double(n) * kCopies * kCopyBytes / 1e9 / copy, double(n) * kDecodes * double(bytes) / 1e9 / decode, decode * 1e3 / kDecodes);
        first = false;
    }
    std::printf("]}\n");
}
