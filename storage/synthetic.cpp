// Synthetic volumes. Every voxel is a pure function of (kind, dims, seed, i, j, k), so slabs
// may be generated in any split and any order and still agree bit for bit.
#include "storage/synthetic.hpp"
#include "storage/dtype.hpp"

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include <tbb/blocked_range2d.h>
#include <tbb/parallel_for.h>

#include "pipeline/error.hpp"

namespace vx::storage {

namespace {

constexpr double kPi = 3.14159265358979323846;

struct KindName {
    SyntheticKind kind;
    std::string_view name;
};
constexpr KindName kKindNames[] = {
    {SyntheticKind::MarschnerLobb, "marschner-lobb"},
    {SyntheticKind::Sphere, "sphere"},
    {SyntheticKind::Box, "box"},
    {SyntheticKind::Shells, "shells"},
    {SyntheticKind::Supernova, "supernova"},
    {SyntheticKind::Plume, "plume"},
};

// ---- deterministic noise: a hash of (key, lattice point), no global state ----

inline std::uint64_t mix64(std::uint64_t x) noexcept
{
    // splitmix64's finalizer: every input bit affects every output bit.
    x ^= x >> 30;
    x *= 0xbf58476d1ce4e5b9ull;
    x ^= x >> 27;
    x *= 0x94d049bb133111ebull;
    x ^= x >> 31;
    return x;
}

constexpr std::uint64_t kPrimeX = 0x9E3779B97F4A7C15ull;
constexpr std::uint64_t kPrimeY = 0xC2B2AE3D27D4EB4Full;
constexpr std::uint64_t kPrimeZ = 0x165667B19E3779F9ull;

/// Dot product of one of Perlin's 12 cube-edge gradients (picked by h) with (x, y, z).
inline double gradientDot(std::uint64_t h, double x, double y, double z) noexcept
{
    switch ((h >> 40) % 12) {
    case 0:
        return x + y;
    case 1:
        return -x + y;
    case 2:
        return x - y;
    case 3:
        return -x - y;
    case 4:
        return x + z;
    case 5:
        return -x + z;
    case 6:
        return x - z;
    case 7:
        return -x - z;
    case 8:
        return y + z;
    case 9:
        return -y + z;
    case 10:
        return y - z;
    default:
        return -y - z;
    }
}

inline double fade(double t) noexcept
{
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
}

inline double lerp(double a, double b, double t) noexcept
{
    return a + t * (b - a);
}

/// 3-D gradient noise (Perlin's improved noise, hashed lattice), roughly in [-1, 1].
double gradientNoise(double x, double y, double z, std::uint64_t key) noexcept
{
    const double fx = std::floor(x);
    const double fy = std::floor(y);
    const double fz = std::floor(z);
    const auto ix = static_cast<std::int64_t>(fx);
    const auto iy = static_cast<std::int64_t>(fy);
    const auto iz = static_cast<std::int64_t>(fz);
    const double dx = x - fx;
    const double dy = y - fy;
    const double dz = z - fz;

    // Hash x, then y, then z, so the 8 corners cost 2 + 4 + 8 mixes.
    std::uint64_t hx[2];
    std::uint64_t hxy[2][2];
    std::uint64_t h[2][2][2];
    for (int a = 0; a < 2; ++a) {
        hx[a] = mix64(key ^ (static_cast<std::uint64_t>(ix + a) * kPrimeX));
        for (int b = 0; b < 2; ++b) {
            hxy[a][b] = mix64(hx[a] ^ (static_cast<std::uint64_t>(iy + b) * kPrimeY));
            for (int c = 0; c < 2; ++c) {
                h[a][b][c] = mix64(hxy[a][b] ^ (static_cast<std::uint64_t>(iz + c) * kPrimeZ));
            }
        }
    }
    const double u = fade(dx);
    const double v = fade(dy);
    const double w = fade(dz);
    const double x00 = lerp(gradientDot(h[0][0][0], dx, dy, dz), gradientDot(h[1][0][0], dx - 1, dy, dz), u);
    const double x10 = lerp(gradientDot(h[0][1][0], dx, dy - 1, dz), gradientDot(h[1][1][0], dx - 1, dy - 1, dz), u);
    const double x01 = lerp(gradientDot(h[0][0][1], dx, dy, dz - 1), gradientDot(h[1][0][1], dx - 1, dy, dz - 1), u);
    const double x11 =
        lerp(gradientDot(h[0][1][1], dx, dy - 1, dz - 1), gradientDot(h[1][1][1], dx - 1, dy - 1, dz - 1), u);
    return lerp(lerp(x00, x10, v), lerp(x01, x11, v), w);
}

/// Fractal Brownian motion: octaves of gradient noise at doubling frequency and halving
/// amplitude, each with its own key and lattice offset; normalized by the total amplitude.
double fbm(double x, double y, double z, std::uint64_t key, int octaves) noexcept
{
    double sum = 0.0;
    double amplitude = 1.0;
    double total = 0.0;
    double frequency = 1.0;
    for (int o = 0; o < octaves; ++o) {
        const std::uint64_t k = mix64(key + static_cast<std::uint64_t>(o + 1) * kPrimeX);
        // An offset in [0, 1) per axis keeps the lattice zero (noise == 0) off the origin.
        const double ox = static_cast<double>(k & 0xffff) / 65536.0;
        const double oy = static_cast<double>((k >> 16) & 0xffff) / 65536.0;
        const double oz = static_cast<double>((k >> 32) & 0xffff) / 65536.0;
        sum += amplitude * gradientNoise(x * frequency + ox, y * frequency + oy, z * frequency + oz, k);
        total += amplitude;
        amplitude *= 0.5;
        frequency *= 2.0;
    }
    return sum / total;
}

inline double clamp01(double v) noexcept
{
    return std::clamp(v, 0.0, 1.0);
}

/// 1 at or below edge0, 0 at or above edge1, smooth between (edge0 < edge1).
inline double fallOff(double edge0, double edge1, double r) noexcept
{
    const double t = std::clamp((r - edge0) / (edge1 - edge0), 0.0, 1.0);
    return 1.0 - t * t * (3.0 - 2.0 * t);
}

// ---- the kinds: value at p in [-1, 1]^3 ----

double marschnerLobb(double x, double y, double z) noexcept
{
    constexpr double kFm = 6.0;
    constexpr double kAlpha = 0.25;
    const double r = std::sqrt(x * x + y * y);
    const double rhoR = std::cos(2.0 * kPi * kFm * std::cos(kPi * r / 2.0));
    return (1.0 - std::sin(kPi * z / 2.0) + kAlpha * (1.0 + rhoR)) / (2.0 * (1.0 + kAlpha));
}

double sphere(double x, double y, double z) noexcept
{
    const double r = std::sqrt(x * x + y * y + z * z);
    return 0.5 * (1.0 + std::cos(kPi * std::min(r, 1.0)));
}

double box(double x, double y, double z) noexcept
{
    return std::abs(x) <= 0.5 && std::abs(y) <= 0.5 && std::abs(z) <= 0.5 ? 1.0 : 0.0;
}

double shells(double x, double y, double z) noexcept
{
    const double r = std::sqrt(x * x + y * y + z * z);
    if (r > 1.0) {
        return 0.0;
    }
    return (0.5 + 0.5 * std::cos(2.0 * kPi * 12.0 * r)) * fallOff(0.9, 1.0, r);
}

/// A turbulent shell of radius ~0.6 around a small dense core, empty between and outside.
double supernova(double x, double y, double z, std::uint64_t key) noexcept
{
    const double r = std::sqrt(x * x + y * y + z * z);
    const double core = r < 0.3 ? 0.9 * std::exp(-(r / 0.07) * (r / 0.07)) : 0.0;
    // The shell term is exp(-((r - 0.6 - 0.12 n1) / 0.08)^2) with |n1| <= 1: below 2e-6 unless
    // |r - 0.6| < 0.12 + 0.08 * 3.6, and the outer fall-off ends at 0.92. Skip the noise there.
    if (r < 0.6 - 0.12 - 0.08 * 3.6 || r >= 0.92) {
        return clamp01(core);
    }
    const double n1 = std::clamp(2.0 * fbm(2.5 * x, 2.5 * y, 2.5 * z, key ^ 0x51ull, 5), -1.0, 1.0);
    const double n2 = clamp01(0.5 + 1.5 * fbm(5.0 * x, 5.0 * y, 5.0 * z, key ^ 0xA7ull, 4));
    const double t = (r - 0.6 - 0.12 * n1) / 0.08;
    const double shell = std::exp(-t * t) * (0.6 + 0.4 * n2) * fallOff(0.82, 0.92, r);
    return clamp01(core + shell);
}

/// Per z-slice state of the plume: where its axis is and how wide it is at that height.
struct PlumeSlice {
    double h = 0;  ///< height in [0, 1]
    double ax = 0; ///< axis position (x, y)
    double ay = 0;
    double radius = 0;
};

PlumeSlice plumeSlice(double z, std::uint64_t key) noexcept
{
    PlumeSlice s;
    s.h = 0.5 * (z + 1.0);
    // The axis wanders more the higher it rises (1-D noise along the height).
    s.ax = 0.5 * s.h * fbm(3.0 * s.h, 0.37, 11.1, key ^ 0x11ull, 3);
    s.ay = 0.5 * s.h * fbm(3.0 * s.h, 5.71, 2.3, key ^ 0x13ull, 3);
    s.radius = 0.07 + 0.3 * s.h;
    return s;
}

/// A plume rising along +z from a source at the bottom, widening and thinning with height.
double plume(double x, double y, double z, const PlumeSlice& s, std::uint64_t key) noexcept
{
    const double d = std::hypot(x - s.ax, y - s.ay);
    // The effective radius is at most 1.4 * radius; beyond 3.7 of those exp(-.) < 2e-6.
    if (d > 3.7 * 1.4 * s.radius) {
        return 0.0;
    }
    const double turbulence = std::clamp(2.0 * fbm(4.0 * x, 4.0 * y, 4.0 * z, key ^ 0x17ull, 4), -1.0, 1.0);
    const double rr = s.radius * (1.0 + 0.4 * turbulence);
    const double puffs = clamp01(0.5 + 1.5 * fbm(6.0 * x, 6.0 * y, 6.0 * z, key ^ 0x19ull, 4));
    return clamp01(std::exp(-(d / rr) * (d / rr)) * (0.35 + 0.65 * puffs) * (1.0 - 0.55 * s.h));
}

/// Fills [z0, z0 + nz) with f(px, py, pz, kLocal), parallel over (z, y) rows.
/// Evaluates f over the box [lo, lo + count) of a dims-sized volume into out (x fastest);
/// f(x, y, z, k) gets the voxel's position in [-1, 1]^3 and its z index within the box.
template <class F> void fill(const Index3& dims, const Index3& lo, const Index3& count, std::span<float> out, const F& f)
{
    const auto axis = [](std::int64_t n, std::int64_t first, std::int64_t cnt) {
        std::vector<double> p(static_cast<std::size_t>(cnt));
        for (std::int64_t i = 0; i < cnt; ++i) {
            const std::int64_t g = first + i;
            p[static_cast<std::size_t>(i)] =
                n == 1 ? 0.0 : 2.0 * static_cast<double>(g) / static_cast<double>(n - 1) - 1.0;
        }
        return p;
    };
    const std::vector<double> px = axis(dims[0], lo[0], count[0]);
    const std::vector<double> py = axis(dims[1], lo[1], count[1]);
    const std::vector<double> pz = axis(dims[2], lo[2], count[2]);
    const std::int64_t nx = count[0];
    const std::int64_t ny = count[1];
    const std::int64_t nz = count[2];
    tbb::parallel_for(tbb::blocked_range2d<std::int64_t>(0, nz, 1, 0, ny, 16),
                      [&](const tbb::blocked_range2d<std::int64_t>& r) {
                          for (std::int64_t k = r.rows().begin(); k != r.rows().end(); ++k) {
                              for (std::int64_t j = r.cols().begin(); j != r.cols().end(); ++j) {
                                  float* row = out.data() + (k * ny + j) * nx;
                                  const double y = py[static_cast<std::size_t>(j)];
                                  const double z = pz[static_cast<std::size_t>(k)];
                                  for (std::int64_t i = 0; i < nx; ++i) {
                                      row[i] = static_cast<float>(f(px[static_cast<std::size_t>(i)], y, z, k));
                                  }
                              }
                          }
                      });
}

} // namespace

SyntheticKind parseSyntheticKind(std::string_view name)
{
    for (const KindName& k : kKindNames) {
        if (k.name == name) {
            return k.kind;
        }
    }
    std::string known;
    for (const KindName& k : kKindNames) {
        known += (known.empty() ? "" : ", ") + std::string(k.name);
    }
    throw InputError("unknown synthetic volume '" + std::string(name) + "' (use " + known + ")");
}

std::string_view syntheticKindName(SyntheticKind kind) noexcept
{
    for (const KindName& k : kKindNames) {
        if (k.kind == kind) {
            return k.name;
        }
    }
    return "?";
}

void generateSlab(SyntheticKind kind, const Index3& dims, std::uint64_t seed, std::int64_t z0, std::int64_t nz,
                  std::span<float> out)
{
    generateBox(kind, dims, seed, {0, 0, z0}, {dims[0], dims[1], nz}, out);
}

void generateBox(SyntheticKind kind, const Index3& dims, std::uint64_t seed, const Index3& lo, const Index3& count,
                 std::span<float> out)
{
    VX_CHECK(dims[0] >= 1 && dims[1] >= 1 && dims[2] >= 1);
    for (int a = 0; a < 3; ++a) VX_CHECK(lo[a] >= 0 && count[a] >= 0 && lo[a] + count[a] <= dims[a]);
    VX_CHECK(out.size() == static_cast<std::size_t>(count[0] * count[1] * count[2]));
    const std::int64_t z0 = lo[2], nz = count[2];
    const std::uint64_t key = mix64(seed ^ (static_cast<std::uint64_t>(kind) + 1) * kPrimeZ);
    switch (kind) {
    case SyntheticKind::MarschnerLobb:
        fill(dims, lo, count, out, [](double x, double y, double z, std::int64_t) { return marschnerLobb(x, y, z); });
        break;
    case SyntheticKind::Sphere:
        fill(dims, lo, count, out, [](double x, double y, double z, std::int64_t) { return sphere(x, y, z); });
        break;
    case SyntheticKind::Box:
        fill(dims, lo, count, out, [](double x, double y, double z, std::int64_t) { return box(x, y, z); });
        break;
    case SyntheticKind::Shells:
        fill(dims, lo, count, out, [](double x, double y, double z, std::int64_t) { return shells(x, y, z); });
        break;
    case SyntheticKind::Supernova:
        fill(dims, lo, count, out, [key](double x, double y, double z, std::int64_t) { return supernova(x, y, z, key); });
        break;
    case SyntheticKind::Plume: {
        std::vector<PlumeSlice> slices(static_cast<std::size_t>(nz));
        for (std::int64_t k = 0; k < nz; ++k) {
            const std::int64_t g = z0 + k;
            const double z = dims[2] == 1 ? 0.0 : 2.0 * static_cast<double>(g) / static_cast<double>(dims[2] - 1) - 1.0;
            slices[static_cast<std::size_t>(k)] = plumeSlice(z, key);
        }
        fill(dims, lo, count, out, [&slices, key](double x, double y, double z, std::int64_t k) {
            return plume(x, y, z, slices[static_cast<std::size_t>(k)], key);
        });
        break;
    }
    }
}

namespace {

class SyntheticVolume final : public VolumeSource {
public:
    SyntheticVolume(SyntheticKind kind, const Index3& dims, std::uint64_t seed, DType dtype, const Vec3d& spacing,
                    const Vec3d& origin)
        : m_kind(kind), m_seed(seed)
    {
        m_info.dims = dims;
        m_info.dtype = dtype;
        m_info.spacing = spacing;
        m_info.origin = origin;
        m_info.name = std::string(syntheticKindName(kind)) + " (synthetic)";
        m_info.readPath = "computed on read";
    }
    const VolumeInfo& info() const noexcept override { return m_info; }
    void read(const Index3& lo, const Index3& count, std::span<float> dst) const override
    {
        generateBox(m_kind, m_info.dims, m_seed, lo, count, dst);
        const double scale = dtypeMax(m_info.dtype);
        if (scale != 1.0)
            for (float& v : dst) v = static_cast<float>(std::round(static_cast<double>(v) * scale)); // as convertFromFloat rounds
    }

private:
    SyntheticKind m_kind;
    std::uint64_t m_seed;
    VolumeInfo m_info;
};

} // namespace

std::unique_ptr<VolumeSource> syntheticVolume(SyntheticKind kind, const Index3& dims, std::uint64_t seed, DType dtype,
                                              const Vec3d& spacing, const Vec3d& origin)
{
    return std::make_unique<SyntheticVolume>(kind, dims, seed, dtype, spacing, origin);
}

} // namespace vx::storage
