// CUDA staging on the host: bricks assembled straight into the upload layout (rows and slices
// padded by one replicated layer) must equal bricks assembled densely and packed afterwards,
// values, ranges and non-finite counts alike, through the HDF5 chunk path and the default one;
// ranges measured block by block as bricks are read must equal a pass over the whole brick.
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <limits>
#include <vector>

#include "gpu/caster.hpp"
#include "stages/brick_source.hpp"
#include "storage/brick_store.hpp"
#include "storage/store_reader.hpp"
#include "memory_volume.hpp"
#include "../scratch_dir.hpp"

using namespace vx;
namespace fs = std::filesystem;

namespace {

/// Boxes across chunk (16^3) borders, one at the volume's far corner, one a single voxel thick.
std::vector<stages::BrickTask> tasks(const storage::Index3& d)
{
    const storage::Index3 boxes[][2] = {{{0, 0, 0}, {17, 17, 17}}, {{13, 5, 30}, {21, 12, 9}}, {{d[0] - 9, d[1] - 7, d[2] - 5}, {9, 7, 5}},
                                        {{3, 4, 5}, {1, 30, 2}}};
    std::vector<stages::BrickTask> out;
    for (const auto& b : boxes) {
        stages::BrickTask t;
        t.id = std::int64_t(out.size());
        t.dataLo = b[0];
        t.dataCount = b[1];
        t.lo = b[0];
        for (int a = 0; a < 3; ++a) { // the last voxel is the apron, unless on the far face (closed)
            t.hi[a] = b[0][a] + b[1][a] - 1;
            if (b[0][a] + b[1][a] == d[a]) t.closedHi |= 1 << a;
        }
        t.levelDims = d;
        out.push_back(t);
    }
    return out;
}

bool sameBits(const std::vector<float>& a, const std::vector<float>& b)
{
    return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

} // namespace

TEST_CASE("Bricks assembled in staging's layout equal bricks packed after a dense assembly")
{
    //! GpuBrickSource assembles bricks to upload in place (readStrided, then padBrick) instead
    //! of assembling densely and packing: same staging bits, same macrocell ranges and counts.
    const storage::Index3 d{40, 36, 44};
    auto volume = test::MemoryVolume::synthetic(storage::SyntheticKind::MarschnerLobb, d);
    volume.at(16, 16, 16) = std::numeric_limits<float>::quiet_NaN(); // on chunk corners
    volume.at(20, 8, 31) = std::numeric_limits<float>::infinity();
    volume.at(39, 35, 43) = -std::numeric_limits<float>::infinity();
    volume.at(16, 5, 6) = std::numeric_limits<float>::quiet_NaN(); // x on the first box's apron, y and z owned
    volume.at(15, 5, 6) = std::numeric_limits<float>::infinity();   // beside it, owned
    const fs::path dir = test::scratchDir("staging_scratch");
    storage::BrickStoreOptions o;
    o.chunk = 16;
    o.levels = 1;
    storage::writeBrickStore(volume, (dir / "s.h5").string(), o);
    const auto store = storage::openStore((dir / "s.h5").string());
    const storage::VolumeSource* sources[] = {&volume, store->levels[0].get()}; // default path, chunk path
    for (const storage::VolumeSource* source : sources) {
        CAPTURE(source->info().name);
        const std::vector<stages::BrickTask> bricks = tasks(d);
        for (const float scale : {1.0f, 0.5f}) {
            CAPTURE(scale);
            std::vector<std::vector<stages::BrickRange>> rangesA(1, std::vector<stages::BrickRange>(bricks.size()));
            std::vector<std::vector<stages::BrickRange>> rangesB = rangesA;
            stages::BrickCache cacheA, cacheB;
            cacheA.configure(1, bricks.size(), 0);
            cacheB.configure(1, bricks.size(), 0);
            stages::BrickSource dense({source}, bricks, rangesA, cacheA), inPlace({source}, bricks, rangesB, cacheB);
            dense.setValueScale(scale);
            inPlace.setValueScale(scale);
            for (const stages::BrickTask& t : bricks) {
                CAPTURE(t.id);
                const int dims[3] = {int(t.dataCount[0]), int(t.dataCount[1]), int(t.dataCount[2])};
                std::vector<float> packed(gpu::stagingFloats(dims), -1.0f), padded(packed.size(), -2.0f);
                stages::BrickSlot a, b;
                dense.load(t, a);
                gpu::packBrick(a.base, a.strideY, a.strideZ, dims, packed.data());
                const long px = dims[0] + 1, py = dims[1] + 1;
                inPlace.load(t, b, padded.data(), px, px * py);
                CHECK(b.base == padded.data());
                gpu::padBrick(dims, padded.data());
                CHECK(sameBits(packed, padded));
                const stages::BrickRange& ra = rangesA[0][std::size_t(t.id)];
                const stages::BrickRange& rb = rangesB[0][std::size_t(t.id)];
                CHECK(sameBits(ra.macroLoHi, rb.macroLoHi));
                CHECK(ra.lo == rb.lo);
                CHECK(ra.hi == rb.hi);
                CHECK(ra.nonFinite == rb.nonFinite);
                // Both measured as read (block by block: a chunk's part of the brick at a time on
                // the chunk path, the whole box on the default one) unless scaled after: equal
                // to one pass over the assembled brick.
                if (scale == 1.0f) {
                    stages::BrickRange whole;
                    stages::measureBrick(t, a.base, a.strideY, a.strideZ, whole);
                    CHECK(sameBits(whole.macroLoHi, ra.macroLoHi));
                    CHECK(whole.lo == ra.lo);
                    CHECK(whole.hi == ra.hi);
                    CHECK(whole.anyFinite == ra.anyFinite);
                    CHECK(whole.nonFinite == ra.nonFinite);
                    CHECK((whole.mx == ra.mx && whole.my == ra.my && whole.mz == ra.mz));
                    // And both equal to the definitions, voxel by voxel: macrocell m spans
                    // voxels [8 m, min(8 m + 8, n - 1)] per axis; non-finite voxels count in
                    // the owned box only.
                    const auto finiteAt = [&](std::int64_t x, std::int64_t y, std::int64_t z) {
                        return a.base[z * a.strideZ + y * a.strideY + x];
                    };
                    const storage::Index3& n = t.dataCount;
                    std::vector<float> expect;
                    for (int mz = 0; mz < ra.mz; ++mz)
                        for (int my = 0; my < ra.my; ++my)
                            for (int mx = 0; mx < ra.mx; ++mx) {
                                float lo = std::numeric_limits<float>::infinity(), hi = -lo;
                                for (std::int64_t z = 8 * mz; z <= std::min<std::int64_t>(8 * mz + 8, n[2] - 1); ++z)
                                    for (std::int64_t y = 8 * my; y <= std::min<std::int64_t>(8 * my + 8, n[1] - 1); ++y)
                                        for (std::int64_t x = 8 * mx; x <= std::min<std::int64_t>(8 * mx + 8, n[0] - 1); ++x) {
                                            const float v = finiteAt(x, y, z);
                                            if (!std::isfinite(v)) continue;
                                            lo = std::min(lo, v);
                                            hi = std::max(hi, v);
                                        }
                                expect.push_back(lo);
                                expect.push_back(hi);
                            }
                    CHECK(sameBits(expect, ra.macroLoHi));
                    std::int64_t bad = 0;
                    for (std::int64_t z = t.lo[2]; z <= t.hi[2] - (((t.closedHi >> 2) & 1) ? 0 : 1); ++z)
                        for (std::int64_t y = t.lo[1]; y <= t.hi[1] - (((t.closedHi >> 1) & 1) ? 0 : 1); ++y)
                            for (std::int64_t x = t.lo[0]; x <= t.hi[0] - ((t.closedHi & 1) ? 0 : 1); ++x)
                                bad += !std::isfinite(volume.at(x, y, z));
                    CHECK(ra.nonFinite == bad);
                }
            }
        }
    }
}
