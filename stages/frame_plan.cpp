#include "stages/frame_plan.hpp"

#include <algorithm>
#include <cmath>

#include "pipeline/error.hpp"

namespace vx::stages {

Bounds VolumeGeometry::bounds() const
{
    Bounds b;
    for (int a = 0; a < 3; ++a) {
        b.lo[a] = origin[std::size_t(a)];
        b.hi[a] = origin[std::size_t(a)] + double(dims[std::size_t(a)] - 1) * spacing[std::size_t(a)];
    }
    return b;
}

hd::VolumeFrame<double> VolumeGeometry::frame() const
{
    hd::VolumeFrame<double> f;
    for (int a = 0; a < 3; ++a) {
        f.origin[a] = origin[std::size_t(a)];
        f.invSpacing[a] = 1.0 / spacing[std::size_t(a)];
        f.extent[a] = double(dims[std::size_t(a)] - 1);
    }
    return f;
}

double VolumeGeometry::minSpacing() const { return std::min({spacing[0], spacing[1], spacing[2]}); }

double VolumeGeometry::defaultOpacityUnit() const
{
    const Bounds b = bounds();
    const double diameter = hd::length(b.hi - b.lo);
    double cells = 1;
    for (std::size_t a = 0; a < 3; ++a) cells *= double(std::max<std::int64_t>(dims[a] - 1, 1));
    const double unit = diameter / std::cbrt(cells);
    return unit > 0 && std::isfinite(unit) ? unit : minSpacing();
}

storage::Index3 brickGrid(const VolumeGeometry& volume, int brickSize)
{
    storage::Index3 grid{};
    for (std::size_t a = 0; a < 3; ++a) grid[a] = std::max<std::int64_t>(1, (volume.dims[a] - 1 + brickSize - 1) / brickSize);
    return grid;
}

void screenFootprint(const Camera& camera, const hd::Vec3d& lo, const hd::Vec3d& hi, int& px0, int& py0, int& px1, int& py1)
{
    const int W = camera.width(), H = camera.height();
    // Bounding rectangle of the projected corners; the whole image when a corner is behind
    // the eye (camera inside or beside the box).
    double minX = 1e300, minY = 1e300, maxX = -1e300, maxY = -1e300;
    for (int c = 0; c < 8; ++c) {
        const hd::Vec3d p{(c & 1 ? hi : lo).x, ((c >> 1) & 1 ? hi : lo).y, ((c >> 2) & 1 ? hi : lo).z};
        double x, y;
        if (!camera.project(p, x, y)) {
            px0 = 0, py0 = 0, px1 = W, py1 = H;
            return;
        }
        minX = std::min(minX, x);
        maxX = std::max(maxX, x);
        minY = std::min(minY, y);
        maxY = std::max(maxY, y);
    }
    // A pixel's ray passes its center (column + 0.5); one pixel of slack on each side keeps
    // rays that graze the silhouette.
    auto first = [](double v, int n) { return int(std::clamp(std::floor(v - 0.5) - 1.0, 0.0, double(n))); };
    auto end = [](double v, int n) { return int(std::clamp(std::ceil(v - 0.5) + 2.0, 0.0, double(n))); };
    px0 = first(minX, W), px1 = end(maxX, W);
    py0 = first(minY, H), py1 = end(maxY, H);
}

FramePlan planFrame(const VolumeGeometry& volume, int brickSize, const Camera& camera)
{
    if (brickSize < 1) throw InputError("--brick must be at least 1");
    FramePlan plan;
    plan.grid = brickGrid(volume, brickSize);
    plan.bricksTotal = plan.grid[0] * plan.grid[1] * plan.grid[2];
    for (std::int64_t bz = 0; bz < plan.grid[2]; ++bz)
        for (std::int64_t by = 0; by < plan.grid[1]; ++by)
            for (std::int64_t bx = 0; bx < plan.grid[0]; ++bx) {
                BrickTask t;
                t.id = (bz * plan.grid[1] + by) * plan.grid[0] + bx;
                const std::int64_t b[3] = {bx, by, bz};
                hd::Vec3d center{};
                hd::Vec3d corner[2];
                for (int a = 0; a < 3; ++a) {
                    const std::size_t ua = std::size_t(a);
                    const std::int64_t last = volume.dims[ua] - 1;
                    t.lo[ua] = std::min(b[a] * brickSize, last);
                    t.hi[ua] = std::min((b[a] + 1) * brickSize, last);
                    if (b[a] == plan.grid[ua] - 1) {
                        t.hi[ua] = last;
                        t.closedHi |= 1 << a;
                    }
                    t.dataLo[ua] = t.lo[ua];
                    t.dataCount[ua] = t.hi[ua] - t.lo[ua] + 1;
                    t.levelDims[ua] = volume.dims[ua];
                    corner[0][a] = volume.origin[ua] + double(t.lo[ua]) * volume.spacing[ua];
                    corner[1][a] = volume.origin[ua] + double(t.hi[ua]) * volume.spacing[ua];
                    center[a] = 0.5 * (corner[0][a] + corner[1][a]);
                }
                screenFootprint(camera, corner[0], corner[1], t.px0, t.py0, t.px1, t.py1);
                if (t.px1 <= t.px0 || t.py1 <= t.py0) {
                    ++plan.bricksOutsideView;
                    continue;
                }
                t.depth = camera.depthOf(center);
                // Ray parameter t is the distance from the eye (perspective) or from the eye
                // plane (parallel); either way it is bounded below over the box by:
                if (camera.parallel()) {
                    double nearest = 1e300;
                    for (int c = 0; c < 8; ++c)
                        nearest = std::min(nearest, camera.depthOf({corner[c & 1].x, corner[(c >> 1) & 1].y, corner[(c >> 2) & 1].z}));
                    t.nearT = nearest;
                } else {
                    const hd::Vec3d& eye = camera.position();
                    hd::Vec3d closest;
                    for (int a = 0; a < 3; ++a) closest[a] = std::clamp(eye[a], corner[0][a], corner[1][a]);
                    t.nearT = hd::length(closest - eye);
                }
                plan.bricks.push_back(t);
            }
    // Visibility order: a ray leaves the eye, so it crosses each brick-grid plane from the
    // eye's side to the far side, at most once. Counting, per axis, the planes between the
    // eye's slab and a brick's, every crossing adds at least one: bricks sorted by that sum
    // come before every brick behind them on any ray (view depth alone does not: two bricks
    // side by side tie, and a ray crossing from one into the other could be cast in the
    // wrong order, sampling behind pixels that are already opaque). Depth breaks ties.
    int eyeSlab[3];
    const hd::Vec3d& eye = camera.position();
    const hd::Vec3d& forward = camera.direction();
    const Bounds box = volume.bounds();
    for (int a = 0; a < 3; ++a) {
        const std::size_t ua = std::size_t(a);
        const int n = int(plan.grid[ua]);
        if (camera.parallel()) // the eye at infinity behind the view direction
            eyeSlab[a] = forward[a] > 0 ? -1 : (forward[a] < 0 ? n : 0);
        else if (eye[a] < box.lo[a])
            eyeSlab[a] = -1;
        else if (eye[a] > box.hi[a])
            eyeSlab[a] = n;
        else
            eyeSlab[a] = int(std::min<double>(n - 1, std::floor((eye[a] - box.lo[a]) / (double(brickSize) * volume.spacing[ua]))));
    }
    const auto order = [&](const BrickTask& t) {
        const std::int64_t b[3] = {t.id % plan.grid[0], (t.id / plan.grid[0]) % plan.grid[1], t.id / (plan.grid[0] * plan.grid[1])};
        std::int64_t sum = 0;
        for (int a = 0; a < 3; ++a)
            if (!(camera.parallel() && forward[a] == 0)) sum += b[a] > eyeSlab[a] ? b[a] - eyeSlab[a] : eyeSlab[a] - b[a];
        return sum;
    };
    for (BrickTask& t : plan.bricks) t.visit = order(t);
    std::stable_sort(plan.bricks.begin(), plan.bricks.end(),
                     [](const BrickTask& a, const BrickTask& b) { return a.visit != b.visit ? a.visit < b.visit : a.depth < b.depth; });
    return plan;
}

} // namespace vx::stages
