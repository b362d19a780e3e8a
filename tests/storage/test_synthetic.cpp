// Synthetic volumes: the closed Marschner-Lobb formula, determinism across slab splits and
// seeds, value bounds, and the empty space the supernova must leave for skipping.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

#include "pipeline/error.hpp"
#include "storage/synthetic.hpp"

using namespace vx::storage;

namespace {

constexpr SyntheticKind kAllKinds[] = {SyntheticKind::MarschnerLobb, SyntheticKind::Sphere,    SyntheticKind::Box,
                                       SyntheticKind::Shells,        SyntheticKind::Supernova, SyntheticKind::Plume};

std::vector<float> generate(SyntheticKind kind, const Index3& d, std::uint64_t seed = 1)
{
    std::vector<float> v(static_cast<std::size_t>(d[0] * d[1] * d[2]));
    generateSlab(kind, d, seed, 0, d[2], v);
    return v;
}

double coordinate(std::int64_t i, std::int64_t n)
{
    return n == 1 ? 0.0 : 2.0 * static_cast<double>(i) / static_cast<double>(n - 1) - 1.0;
}

/// Marschner & Lobb (1994), "An evaluation of reconstruction filters for volume rendering".
double marschnerLobbReference(double x, double y, double z)
{
    const double pi = std::acos(-1.0);
    const double fM = 6.0;
    const double alpha = 0.25;
    const double rhoR = std::cos(2.0 * pi * fM * std::cos(pi * std::hypot(x, y) / 2.0));
    return (1.0 - std::sin(pi * z / 2.0) + alpha * (1.0 + rhoR)) / (2.0 * (1.0 + alpha));
}

bool bitwiseEqual(const std::vector<float>& a, const std::vector<float>& b)
{
    return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

} // namespace

TEST_CASE("Marschner-Lobb voxels equal the closed formula")
{
    //! The test signal is exactly the published one, sampled at p = 2 i / (n - 1) - 1.
    const Index3 d{41, 33, 25};
    const std::vector<float> v = generate(SyntheticKind::MarschnerLobb, d);
    const Index3 voxels[] = {{0, 0, 0}, {40, 32, 24}, {20, 16, 12}, {7, 30, 3}, {33, 1, 20}, {13, 13, 13}};
    for (const Index3& ijk : voxels) {
        CAPTURE(ijk[0]);
        CAPTURE(ijk[1]);
        CAPTURE(ijk[2]);
        const double expected =
            marschnerLobbReference(coordinate(ijk[0], d[0]), coordinate(ijk[1], d[1]), coordinate(ijk[2], d[2]));
        const float got = v[static_cast<std::size_t>((ijk[2] * d[1] + ijk[1]) * d[0] + ijk[0])];
        CHECK(got == doctest::Approx(expected).epsilon(1e-6));
    }
}

TEST_CASE("Generated volumes do not depend on how they are split into slabs")
{
    //! Each voxel is a pure function of (kind, dims, seed, i, j, k): slabs of any size agree bit for bit.
    const Index3 d{23, 19, 17};
    for (SyntheticKind kind : kAllKinds) {
        CAPTURE(syntheticKindName(kind));
        const std::vector<float> whole = generate(kind, d, 7);
        for (std::int64_t slab : {1, 5, 16}) {
            std::vector<float> pieces(whole.size());
            // Back to front, to show order does not matter either.
            for (std::int64_t z0 = (d[2] - 1) / slab * slab; z0 >= 0; z0 -= slab) {
                const std::int64_t nz = std::min(slab, d[2] - z0);
                generateSlab(
                    kind, d, 7, z0, nz,
                    std::span<float>(pieces.data() + z0 * d[0] * d[1], static_cast<std::size_t>(nz * d[0] * d[1])));
            }
            CAPTURE(slab);
            CHECK(bitwiseEqual(pieces, whole));
        }
        CHECK(bitwiseEqual(generate(kind, d, 7), whole)); // and run to run
    }
}

TEST_CASE("Every kind stays within [0, 1] and is not constant")
{
    //! Values feed transfer functions defined on [0, 1] (and u8/u16 scaling in `voxstream make`).
    const Index3 d{40, 36, 44};
    for (SyntheticKind kind : kAllKinds) {
        CAPTURE(syntheticKindName(kind));
        const std::vector<float> v = generate(kind, d);
        const auto [lo, hi] = std::minmax_element(v.begin(), v.end());
        CHECK(*lo >= 0.0f);
        CHECK(*hi <= 1.0f);
        CHECK(*hi - *lo > 0.5f);
        CHECK(std::all_of(v.begin(), v.end(), [](float x) { return std::isfinite(x); }));
    }
}

TEST_CASE("The supernova leaves at least 30% of its voxels empty")
{
    //! Empty-space skipping is measured on it: space outside and inside the shell must be ~0.
    const Index3 d{64, 64, 64};
    const std::vector<float> v = generate(SyntheticKind::Supernova, d);
    const auto empty = std::count_if(v.begin(), v.end(), [](float x) { return x < 1e-3f; });
    CHECK(static_cast<double>(empty) >= 0.3 * static_cast<double>(v.size()));
    // Yet it has a dense shell and core, not only noise.
    CHECK(*std::max_element(v.begin(), v.end()) > 0.6f);
    CHECK(v[static_cast<std::size_t>((32 * 64 + 32) * 64 + 32)] > 0.5f); // the core, at the center
    CHECK(v[0] == 0.0f);                                                 // a corner, outside
}

TEST_CASE("The plume rises along z and leaves most of a 1:1:4 volume empty")
{
    //! Meant for tall volumes: dense near its source at the bottom, empty around it.
    const Index3 d{32, 32, 128};
    const std::vector<float> v = generate(SyntheticKind::Plume, d);
    const auto empty = std::count_if(v.begin(), v.end(), [](float x) { return x < 1e-3f; });
    CHECK(static_cast<double>(empty) >= 0.3 * static_cast<double>(v.size()));
    const auto slice = [&](std::int64_t k) {
        double sum = 0;
        for (std::int64_t i = 0; i < d[0] * d[1]; ++i) {
            sum += v[static_cast<std::size_t>(k * d[0] * d[1] + i)];
        }
        return sum;
    };
    CHECK(slice(2) > 0.0);
    CHECK(slice(120) > 0.0);
}

TEST_CASE("The seed changes noise-based kinds and no others")
{
    //! Seeds pick a different turbulent volume; analytic kinds ignore them.
    const Index3 d{24, 24, 24};
    CHECK_FALSE(bitwiseEqual(generate(SyntheticKind::Supernova, d, 1), generate(SyntheticKind::Supernova, d, 2)));
    CHECK_FALSE(bitwiseEqual(generate(SyntheticKind::Plume, d, 1), generate(SyntheticKind::Plume, d, 2)));
    CHECK(bitwiseEqual(generate(SyntheticKind::Sphere, d, 1), generate(SyntheticKind::Sphere, d, 2)));
}

TEST_CASE("Axes of one voxel map to the center and analytic kinds have their closed values")
{
    //! p = 0 when n == 1; the sphere is 1 at its center, the box 1 inside and 0 outside.
    CHECK(generate(SyntheticKind::Sphere, {1, 1, 1}) == std::vector<float>{1.0f});
    CHECK(generate(SyntheticKind::Box, {1, 1, 1}) == std::vector<float>{1.0f});
    const std::vector<float> box = generate(SyntheticKind::Box, {5, 5, 5}); // p = -1, -0.5, 0, 0.5, 1
    CHECK(box[0] == 0.0f);
    CHECK(box[(1 * 5 + 1) * 5 + 1] == 1.0f);
    CHECK(box[(2 * 5 + 2) * 5 + 4] == 0.0f);
    const std::vector<float> sphere = generate(SyntheticKind::Sphere, {5, 1, 1}); // r = 1, 0.5, 0, 0.5, 1
    CHECK(sphere[0] == doctest::Approx(0.0));
    CHECK(sphere[1] == doctest::Approx(0.5));
    CHECK(sphere[2] == doctest::Approx(1.0));
}

TEST_CASE("Kind names round-trip and unknown names are an InputError")
{
    //! `voxstream make KIND` accepts exactly the documented names.
    for (SyntheticKind kind : kAllKinds) {
        CHECK(parseSyntheticKind(syntheticKindName(kind)) == kind);
    }
    CHECK(syntheticKindName(SyntheticKind::MarschnerLobb) == "marschner-lobb");
    CHECK_THROWS_AS(parseSyntheticKind("torus"), vx::InputError);
}
