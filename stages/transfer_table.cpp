#include "stages/transfer_table.hpp"

#include <algorithm>
#include <cmath>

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

} // namespace vx::stages
