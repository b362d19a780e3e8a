/// @file stages/transfer_table.hpp
/// @brief A transfer function sampled into the table the ray-cast core reads (hd::TfTable),
///        with the opacity correction for the step precomputed. Host compilers only.
#pragma once

#include <array>
#include <vector>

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
    /// An upper bound of the opacity over data values in [vlo, vhi]: 0 means a brick with
    /// this value range contributes nothing (empty-space skipping may drop it).
    double maxAlpha(double vlo, double vhi) const noexcept;
    /// Table color at data value v (MIP pixels).
    std::array<float, 3> color(double v) const noexcept;

private:
    std::vector<float> m_rgbaStep;
    std::vector<float> m_alphaUnit;
    int m_size;
    double m_lo, m_hi, m_scale;
};

} // namespace vx::stages
