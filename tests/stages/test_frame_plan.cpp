#include <doctest/doctest.h>

#include <algorithm>
#include <string>
#include <unordered_map>

#include "stages/cpu/dvr_packet.hpp"
#include "stages/frame_plan.hpp"

using namespace vx;

namespace {

/// Plan position of each brick id.
std::unordered_map<std::int64_t, std::size_t> positions(const stages::FramePlan& plan)
{
    std::unordered_map<std::int64_t, std::size_t> at;
    for (std::size_t i = 0; i < plan.bricks.size(); ++i) at[plan.bricks[i].id] = i;
    return at;
}

} // namespace

TEST_CASE("the frame plan lists every brick before the bricks behind it on any ray")
{
    //! Bricks behind a pixel's terminated ray skip it (and are culled unread) only if the brick
    //! where it terminated was cast first: view depth alone ties side-by-side bricks.
    const stages::VolumeGeometry volume{{101, 71, 93}, {1.0, 1.5, 0.75}, {-3, 2, 5}};
    const int brick = 16;
    const stages::Bounds bounds = volume.bounds();
    struct View {
        double azimuth, elevation, dolly;
        bool parallel;
    };
    // Outside the volume on every axis, on some axes, looking along an axis, from inside
    // (dolly moves the eye to the focal point's side), and parallel projections.
    for (const View v : {View{0, 0, 1, false}, View{30, 20, 1, false}, View{-140, -35, 1, false}, View{90, 0, 1, false},
                         View{12, 70, 1, false}, View{25, 10, 4, false}, View{200, -15, 6, false}, View{0, 0, 1, true},
                         View{-60, 40, 1, true}}) {
        CAPTURE(v.azimuth);
        CAPTURE(v.elevation);
        CAPTURE(v.dolly);
        CAPTURE(v.parallel);
        stages::CameraOptions o;
        o.width = 96;
        o.height = 80;
        o.azimuth = v.azimuth;
        o.elevation = v.elevation;
        o.dolly = v.dolly;
        o.parallel = v.parallel;
        const stages::Camera camera(bounds, o);
        const stages::FramePlan plan = stages::planFrame(volume, brick, camera);
        REQUIRE(!plan.bricks.empty());
        const auto at = positions(plan);
        const hd::Vec3d eye = camera.position(), forward = camera.direction();
        int pairs = 0;
        for (const stages::BrickTask& t : plan.bricks)
            for (int a = 0; a < 3; ++a) {
                // The next brick along axis a and the plane they share.
                std::int64_t b[3] = {t.id % plan.grid[0], (t.id / plan.grid[0]) % plan.grid[1], t.id / (plan.grid[0] * plan.grid[1])};
                if (b[a] + 1 >= plan.grid[std::size_t(a)]) continue;
                ++b[a];
                const std::int64_t next = (b[2] * plan.grid[1] + b[1]) * plan.grid[0] + b[0];
                const auto it = at.find(next);
                if (it == at.end()) continue; // outside the view
                const double plane = volume.origin[std::size_t(a)] + double(t.hi[std::size_t(a)]) * volume.spacing[std::size_t(a)];
                // Rays cross the plane from the eye's side (parallel: along the view direction).
                const double side = v.parallel ? -forward[a] : eye[a] - plane;
                if (side == 0) continue; // no ray passes from one into the other
                const bool lowFirst = side < 0;
                const std::size_t low = at.at(t.id), high = it->second;
                CHECK((lowFirst ? low < high : high < low));
                ++pairs;
            }
        CHECK(pairs > 100);
    }
}

TEST_CASE("rays per voxel column follow the image's pixels per voxel")
{
    //! The 16-lane loop prefetches where a brick has fewer rays than voxel columns: the
    //! estimate must follow the footprint (about 16x the pixels at 4x the image) over the largest face.
    const stages::VolumeGeometry volume{{81, 81, 81}, {1, 1, 1}, {0, 0, 0}};
    const stages::Bounds bounds = volume.bounds();
    double total[2] = {0, 0};
    for (int s = 0; s < 2; ++s) {
        stages::CameraOptions o;
        o.width = 70 * (s ? 4 : 1);
        o.height = 61 * (s ? 4 : 1);
        const stages::FramePlan plan = stages::planFrame(volume, 32, stages::Camera(bounds, o));
        REQUIRE(!plan.bricks.empty());
        for (const stages::BrickTask& t : plan.bricks) {
            const std::int64_t face = std::max({t.dataCount[0] * t.dataCount[1], t.dataCount[1] * t.dataCount[2], t.dataCount[0] * t.dataCount[2]});
            CHECK(t.raysPerColumn() == doctest::Approx(double(t.footprintPixels()) / double(face)));
            // The bit-for-bit packet test (test_render) renders this scene at 70x61, where every
            // brick prefetches, and at 4x, where none does.
            CHECK((t.raysPerColumn() < stages::kPrefetchRaysPerColumn) == (s == 0));
            total[s] += t.raysPerColumn();
        }
    }
    // Footprints are whole pixels rounded outward: at 4x, about 16x the rays (less rounding).
    CHECK(total[1] > 10 * total[0]);
    CHECK(total[1] < 16 * total[0]);
}

TEST_CASE("the default opacity unit is ParaView's: the diagonal over the cube root of the cells")
{
    //! Hand-computed for the CT head's grid, and the values pvpython 5.11 gave its volume
    //! representation's ScalarOpacityUnitDistance on these grids (vtkSMBoundsDomain,
    //! approximate_cell_length). A single voxel has no diagonal (ParaView: 0): the spacing.
    const auto unit = [](storage::Index3 dims, storage::Vec3d spacing) {
        return stages::VolumeGeometry{dims, spacing, {3, -2, 7}}.defaultOpacityUnit();
    };
    const double ct = std::sqrt(2 * std::pow(255 * 0.957, 2) + std::pow(107 * 1.5, 2)) / std::cbrt(255.0 * 255.0 * 107.0);
    CHECK(unit({256, 256, 108}, {0.957, 0.957, 1.5}) == doctest::Approx(ct).epsilon(1e-14));
    CHECK(unit({256, 256, 108}, {0.957, 0.957, 1.5}) == doctest::Approx(1.993712230440332).epsilon(1e-14));
    CHECK(unit({40, 30, 20}, {0.957, 0.957, 1.5}) == doctest::Approx(1.9620353990727553).epsilon(1e-14));
    CHECK(unit({10, 50, 3}, {2, 0.5, 1}) == doctest::Approx(3.1769444217482965).epsilon(1e-14));
    CHECK(unit({20, 30, 1}, {1, 1, 1}) == doctest::Approx(4.2289741862892285).epsilon(1e-14));
    CHECK(unit({20, 1, 1}, {1, 2, 3}) == doctest::Approx(7.1203673589019925).epsilon(1e-14));
    CHECK(unit({1, 1, 1}, {0.5, 2, 3}) == 0.5);
}
