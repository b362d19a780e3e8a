#include "stages/transfer_table.hpp"

#include <algorithm>
#include <cmath>

#include <tbb/parallel_for.h>

#include "pipeline/error.hpp"

namespace vx::stages {

TransferTable::TransferTable(const TransferFunction& tf, double lo, double hi, double stepOverUnit, int size)
    : m_rgbaStep(std::size_t(size) * 4), m_alphaUnit(std::size_t(size)), m_size(size), m_lo(lo), m_hi(hi)
{
    VX_CHECK(size >= 2 && hi > lo && stepOverUnit > 0);
    m_scale = double(size - 1) / (hi - lo);
    for (int i = 0; i < size; ++i) {
        const double x = double(i) / double(size - 1);
        const auto rgb = tf.color(x);
        const double a = std::clamp(tf.alpha(x), 0.0, 1.0);
        const double aStep = a >= 1.0 ? 1.0 : 1.0 - std::pow(1.0 - a, stepOverUnit);
        float* e = &m_rgbaStep[std::size_t(i) * 4];
        e[0] = float(rgb[0]);
        e[1] = float(rgb[1]);
        e[2] = float(rgb[2]);
        e[3] = float(aStep);
        m_alphaUnit[std::size_t(i)] = float(a);
    }
    m_nonzeroPrefix.assign(std::size_t(size) + 1, 0);
    for (int i = 0; i < size; ++i)
        m_nonzeroPrefix[std::size_t(i) + 1] = m_nonzeroPrefix[std::size_t(i)] + (m_alphaUnit[std::size_t(i)] > 0 ? 1 : 0);
}

std::array<float, 3> TransferTable::color(double v) const noexcept
{
    float rgb[3], aStep, aUnit;
    view().classify(float(v), rgb, aStep, aUnit);
    return {rgb[0], rgb[1], rgb[2]};
}

PreintegratedTable::PreintegratedTable(const TransferTable& table, double stepOverUnit, int size)
    : m_rgba(std::size_t(size) * std::size_t(size) * 4), m_size(size)
{
    VX_CHECK(size >= 2 && stepOverUnit > 0);
    const hd::TfTable tf = table.view();
    const int m = tf.size;
    // Extinction per opacity unit, -ln(1 - a), capped where a = 1 (e^-40: opaque in float).
    const auto tauOf = [](double a) { return a >= 1.0 - 1e-17 ? 40.0 : std::min(40.0, -std::log1p(-a)); };
    const auto fine = [&](double x, double rgb[3], double& a) { // the table's linear interpolation at node position x
        const int k = std::min(int(x), m - 2);
        const double w = x - double(k);
        const float* e0 = tf.rgbaStep + 4 * k;
        for (int c = 0; c < 3; ++c) rgb[c] = double(e0[c]) + (double(e0[c + 4]) - double(e0[c])) * w;
        a = double(tf.alphaUnit[k]) + (double(tf.alphaUnit[k + 1]) - double(tf.alphaUnit[k])) * w;
    };
    // Prefix integrals of tau and c tau over the table's nodes; 8 midpoint pieces per cell,
    // since tau is not linear between nodes even where the opacity is.
    std::vector<double> tau(std::size_t(m), 0.0), ctau(std::size_t(m) * 3, 0.0);
    constexpr int kSub = 8;
    for (int k = 0; k + 1 < m; ++k) {
        double t = 0, c[3] = {0, 0, 0};
        for (int s = 0; s < kSub; ++s) {
            double rgb[3], a;
            fine(double(k) + (double(s) + 0.5) / kSub, rgb, a);
            const double ta = tauOf(a) / kSub;
            t += ta;
            for (int ch = 0; ch < 3; ++ch) c[ch] += ta * rgb[ch];
        }
        tau[std::size_t(k) + 1] = tau[std::size_t(k)] + t;
        for (int ch = 0; ch < 3; ++ch) ctau[3 * std::size_t(k + 1) + std::size_t(ch)] = ctau[3 * std::size_t(k) + std::size_t(ch)] + c[ch];
    }
    const hd::PreintPrefix prefix{tau.data(), ctau.data(), m};
    const double nodeToFine = double(m - 1) / double(size - 1);
    m_lo = tf.lo;
    m_scale = float(double(tf.scale) / nodeToFine);
    tbb::parallel_for(0, size, [&](int i) {
        for (int j = 0; j < size; ++j) {
            const double xf = double(i) * nodeToFine, xb = double(j) * nodeToFine;
            double rgb[3], a;
            fine(xf, rgb, a);
            const double aStep = a >= 1.0 ? 1.0 : 1.0 - std::pow(1.0 - a, stepOverUnit);
            const double homogeneous[4] = {rgb[0] * aStep, rgb[1] * aStep, rgb[2] * aStep, aStep};
            // A piece spans at most 8 cells of the fine table (4096 entries: the spike of a
            // sharp transfer function stays resolved), at most 64 pieces per entry.
            const int pieces = std::clamp(int(std::ceil(std::abs(xb - xf) / 8.0)), 1, 64);
            hd::preintegrateEntry(prefix, xf, xb, stepOverUnit, pieces, homogeneous,
                                  &m_rgba[4 * (std::size_t(i) * std::size_t(size) + std::size_t(j))]);
        }
    });
}

} // namespace vx::stages
