// Fuzz target: the brick store's metadata checks (storage::store_checks), fed every value a
// crafted file could hold: root attributes (any double, NaN and infinities included), level
// shapes and chunk shapes, statistics shapes and values. What they accept must be safe to
// size from: chunk grids bounded, statistics bracketing the stored values.
#include <fuzzer/FuzzedDataProvider.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <vector>

#include "storage/store_reader.hpp"
#include "tests/fuzz/fuzz_util.hpp"

namespace {

using vx::storage::Index3;

double anyDouble(FuzzedDataProvider& in)
{
    const std::uint64_t bits = in.ConsumeIntegral<std::uint64_t>();
    double v = 0;
    std::memcpy(&v, &bits, sizeof v);
    return v;
}

/// Mostly plausible sizes, sometimes any 64-bit value.
std::int64_t size(FuzzedDataProvider& in)
{
    switch (in.ConsumeIntegralInRange(0, 3)) {
    case 0:
        return in.ConsumeIntegral<std::int64_t>();
    case 1:
        return std::int64_t(1) << in.ConsumeIntegralInRange(0, 62);
    default:
        return in.ConsumeIntegralInRange<std::int64_t>(-2, 300);
    }
}

} // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t bytes)
{
    FuzzedDataProvider in(data, bytes);
    namespace sc = vx::storage::store_checks;
    vx::fuzz::expectOnlyInputErrors([&] {
        const bool plausible = in.ConsumeBool();
        const double version = plausible ? 1.0 : anyDouble(in);
        const double chunk = plausible ? double(in.ConsumeIntegralInRange(1, 80)) : anyDouble(in);
        const double levels = plausible ? double(in.ConsumeIntegralInRange(1, 8)) : anyDouble(in);
        const sc::Root root = sc::checkRoot(version, chunk, levels, "fuzz.h5");
        VX_FUZZ_EXPECT(root.chunk >= 1 && root.chunk <= 4096 && root.levels >= 1 && root.levels <= 64);
        std::optional<Index3> parent;
        for (int k = 0; k < root.levels && in.remaining_bytes() > 0; ++k) {
            Index3 dims;
            if (parent && in.ConsumeBool()) {
                for (int a = 0; a < 3; ++a) dims[std::size_t(a)] = ((*parent)[std::size_t(a)] + 1) / 2;
            } else {
                for (std::int64_t& d : dims) d = size(in);
            }
            std::optional<Index3> chunkShape;
            if (in.ConsumeBool()) {
                Index3 c;
                for (int a = 0; a < 3; ++a)
                    c[std::size_t(a)] = in.ConsumeBool() ? root.chunk : std::min<std::int64_t>(root.chunk, dims[std::size_t(a)]);
                if (in.ConsumeProbability<double>() < 0.1) c[std::size_t(in.ConsumeIntegralInRange(0, 2))] = size(in);
                chunkShape = c;
            }
            const Index3 grid = sc::checkLevel("fuzz.h5:/levels/" + std::to_string(k), k, dims, chunkShape,
                                               parent ? &*parent : nullptr, root.chunk);
            const std::int64_t chunks = grid[0] * grid[1] * grid[2];
            VX_FUZZ_EXPECT(grid[0] >= 1 && grid[1] >= 1 && grid[2] >= 1 && chunks <= sc::kMaxChunksPerLevel);
            for (int a = 0; a < 3; ++a)
                VX_FUZZ_EXPECT(grid[std::size_t(a)] * (*chunkShape)[std::size_t(a)] >= dims[std::size_t(a)]);

            std::vector<std::uint64_t> shape{std::uint64_t(grid[2]), std::uint64_t(grid[1]), std::uint64_t(grid[0]), 2};
            if (in.ConsumeProbability<double>() < 0.2) {
                shape.resize(in.ConsumeIntegralInRange<std::size_t>(0, 6));
                for (std::uint64_t& s : shape) s = in.ConsumeIntegral<std::uint64_t>() % 300;
            }
            sc::checkStatsShape("fuzz.h5:/stats/" + std::to_string(k), shape, grid);

            // Statistics values: as many as the bytes allow, up to one level's worth.
            std::vector<double> values(std::size_t(std::min<std::int64_t>(chunks, 4096)) * 2);
            for (std::size_t i = 0; i < values.size(); i += 2) {
                const double a = anyDouble(in), b = anyDouble(in);
                values[i] = in.ConsumeBool() ? std::fmin(a, b) : a;
                values[i + 1] = in.ConsumeBool() ? std::fmax(a, b) : b;
            }
            const std::vector<float> stats = sc::statsToFloat(values, "fuzz.h5:/stats/" + std::to_string(k));
            VX_FUZZ_EXPECT(stats.size() == values.size());
            for (std::size_t i = 0; i < values.size(); i += 2) {
                const bool none = std::isinf(values[i]) && values[i] > 0 && std::isinf(values[i + 1]) && values[i + 1] < 0;
                if (!none) {
                    VX_FUZZ_EXPECT(double(stats[i]) <= values[i] && double(stats[i + 1]) >= values[i + 1]);
                    VX_FUZZ_EXPECT(stats[i] <= stats[i + 1]);
                }
            }
            // against the level's value_range, and the level's geometry against a parent's
            // (refusals here end no iteration: the next levels are still checked)
            try {
                sc::checkStatsRange("fuzz.h5:/stats/" + std::to_string(k), values,
                                    in.ConsumeBool() ? std::optional(std::pair{anyDouble(in), anyDouble(in)}) : std::nullopt,
                                    "fuzz.h5:/levels/" + std::to_string(k));
                const vx::storage::LevelGeometry fine{dims, {anyDouble(in), anyDouble(in), anyDouble(in)},
                                                      {anyDouble(in), anyDouble(in), anyDouble(in)}};
                const vx::storage::LevelGeometry coarse{dims, {anyDouble(in), anyDouble(in), anyDouble(in)},
                                                        {anyDouble(in), anyDouble(in), anyDouble(in)}};
                sc::checkLevelGeometry("fuzz.h5:/levels/" + std::to_string(k), coarse, fine);
            } catch (const vx::InputError&) {
            }
            parent = dims;
        }
    });
    return 0;
}
