/// @file stages/transfer_table.hpp
/// @brief A transfer function sampled into the table the ray-cast core reads (hd::TfTable),
///        with the opacity correction for the step precomputed. Host compilers only.
#pragma once

#include <array>
#include <cmath>
#include <vector>

#include "gpu/hd/preintegration.hpp"
#include "gpu/hd/raycast.hpp"
#include "stages/transfer_function.hpp"

namespace vx::stages {

class TransferTable {
public:
    /// Samples tf at `size` points over [lo, hi] (hi > lo). stepOverUnit = dt / opacity unit:
    /// the full-step opacity is 1 - (1 - a)^(dt / unit).
    TransferTable(const TransferFunction& tf, double lo, double hi, double stepOverUnit, int size = 4096);

    hd::TfTable view() const noexcept
    {
        return {m_rgbaStep.data(), m_alphaUnit.data(), m_size, float(m_lo), float(m_scale)};
    }
    double lo() const noexcept { return m_lo; }
    double hi() const noexcept { return m_hi; }
    /// True when some table entry touching [vlo, vhi] has opacity > 0. O(1): used per
    /// macrocell per frame. False means samples with values in the range add exactly nothing.
    bool anyAlpha(double vlo, double vhi) const noexcept
    {
        const int i0 = index(vlo, false), i1 = index(vhi, true);
        return m_nonzeroPrefix[std::size_t(i1) + 1] > m_nonzeroPrefix[std::size_t(i0)];
    }
    /// Table color at data value v (MIP pixels).
    std::array<float, 3> color(double v) const noexcept;

private:
    int index(double v, bool up) const noexcept
    {
        const double f = (v - m_lo) * m_scale;
        const double c = f < 0 ? 0 : (f > m_size - 1 ? m_size - 1 : f);
        return int(up ? std::ceil(c) : std::floor(c));
    }

    std::vector<int> m_nonzeroPrefix; ///< [i]: entries with opacity > 0 among the first i
    std::vector<float> m_rgbaStep;
    std::vector<float> m_alphaUnit;
    int m_size;
    double m_lo, m_hi, m_scale;
};

/// The pre-integrated transfer function (hd::PreintTable) of a TransferTable, for interior
/// segments of one full step (the table's stepOverUnit = dt / unit): size x size entries over
/// the same value range. Built once per renderer: size^2 entries, each an integral.
class PreintegratedTable {
public:
    static constexpr int kDefaultSize = 512;
    PreintegratedTable(const TransferTable& table, double stepOverUnit, int size = kDefaultSize);

    hd::PreintTable view() const noexcept { return {m_rgba.data(), m_size, m_lo, m_scale}; }

private:
    std::vector<float> m_rgba;
    int m_size;
    float m_lo, m_scale;
};

} // namespace vx::stages
