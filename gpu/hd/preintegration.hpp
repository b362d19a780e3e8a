/// @file gpu/hd/preintegration.hpp
/// @brief Pre-integrated transfer function (Engel, Kraus and Ertl 2001): a 2-D table over
///        (front value, back value) of the color and opacity of one interior segment (length
///        dt) along which the value varies linearly (the DVR march that reads it is
///        hd::marchDvrPreintegrated, gpu/hd/dvr.hpp). g++ and nvcc.
///
/// Why: the midpoint rule (hd::marchDvr) sees the transfer function only at one value per
/// segment, so a narrow opacity spike between two samples is missed outright at a coarse step.
/// Here each interior segment i = [start(i), end(i)] looks up the values at its two ends; the
/// table holds the exact emission-absorption integral of the transfer function over every
/// value the segment passes through, so the spike is counted whatever the step.
///
/// Model (the same as the midpoint rule's, so a homogeneous segment gives the same numbers):
/// extinction tau(s) = -ln(1 - a_tf(s)) / unit, emission c(s) tau(s); a segment of length d
/// with values s(t) linear from sf to sb has
///   alpha = 1 - exp(-int_0^d tau(s(t)) dt),  rgb = int_0^d c tau exp(-int_0^t tau) dt.
/// preintegrateEntry computes one table entry from prefix integrals of tau and c tau over the
/// value axis; the host builds the table once per transfer function and step
/// (stages::PreintegratedTable) and hands its flat array to PreintTable.
///
/// Layout of the table (PreintTable::rgba, flat, pointer-free, so the same bytes can go to
/// the device): size * size entries of 4 floats (premultiplied r, g, b, alpha), back value
/// fastest: entry (front f, back b) at rgba[4 * (f * size + b)]; a value v sits at table
/// position (v - lo) * scale, clamped to [0, size - 1].
#pragma once

#include <cmath>

#include "gpu/hd/config.hpp"
#include "gpu/hd/raycast.hpp"
#include "gpu/hd/vec.hpp"

namespace vx::hd {

/// The pre-integrated table for interior segments of length dt (see the file comment).
struct PreintTable {
    const float* rgba; ///< size * size * 4, entry (front, back) at 4 * (front * size + back)
    int size;
    float lo, scale; ///< table position = (v - lo) * scale, clamped to [0, size - 1]

    /// Premultiplied color and opacity of a segment whose value goes linearly from sf to sb
    /// (bilinear in the table).
    template <class T>
    VX_HD_INLINE void lookup(T sf, T sb, T out[4]) const
    {
        const T top = T(size - 1);
        const T ff = clampv((sf - T(lo)) * T(scale), T(0), top), fb = clampv((sb - T(lo)) * T(scale), T(0), top);
        int i = int(ff), j = int(fb);
        if (i > size - 2) i = size - 2;
        if (j > size - 2) j = size - 2;
        const T wi = ff - T(i), wj = fb - T(j);
        const float* e00 = rgba + 4 * (long(i) * size + j);
        const float* e10 = e00 + 4 * long(size);
        for (int c = 0; c < 4; ++c) {
            const T a = T(e00[c]) + (T(e00[c + 4]) - T(e00[c])) * wj;
            const T b = T(e10[c]) + (T(e10[c + 4]) - T(e10[c])) * wj;
            out[c] = a + (b - a) * wi;
        }
    }
};

/// Prefix integrals of the transfer function over its value axis, the input of
/// preintegrateEntry: at node k (k = 0..count-1, nodes evenly spaced over the table's value
/// range) tau[k] = int_0^k tau(x) dx and ctau[3 k + c] = int_0^k c_c(x) tau(x) dx, with x in
/// node units and tau per opacity unit. Values between nodes interpolate linearly.
struct PreintPrefix {
    const double* tau;
    const double* ctau;
    int count;

    VX_HD_INLINE void at(double x, double& t, double c[3]) const
    {
        x = clampv(x, 0.0, double(count - 1));
        int k = int(x);
        if (k > count - 2) k = count - 2;
        const double w = x - double(k);
        t = tau[k] + (tau[k + 1] - tau[k]) * w;
        for (int ch = 0; ch < 3; ++ch) c[ch] = ctau[3 * k + ch] + (ctau[3 * (k + 1) + ch] - ctau[3 * k + ch]) * w;
    }
};

/// One table entry: a segment of length lengthOverUnit (opacity units) whose value goes
/// linearly from node position xf to xb (PreintPrefix node units). The segment is cut into
/// `pieces` sub-segments; each takes its exact opacity from the prefix of tau and the
/// tau-weighted mean color over its values, and they are composited front to back (the only
/// approximation: the order of emission inside one piece). homogeneous[4] is the entry for
/// xf == xb (the midpoint rule's value at that node), used when the span is empty.
VX_HD_INLINE void preintegrateEntry(const PreintPrefix& p, double xf, double xb, double lengthOverUnit, int pieces,
                                    const double homogeneous[4], float out[4])
{
    const double span = xb - xf;
    if (!(span > 1e-9 || span < -1e-9)) {
        for (int c = 0; c < 4; ++c) out[c] = float(homogeneous[c]);
        return;
    }
    double r = 0, g = 0, b = 0, t = 1;
    double t0, c0[3];
    p.at(xf, t0, c0);
    for (int k = 1; k <= pieces; ++k) {
        const double x1 = xf + span * double(k) / double(pieces);
        double t1, c1[3];
        p.at(x1, t1, c1);
        const double dx = span / double(pieces);
        // Mean extinction over the piece's values times its length: dividing by dx keeps the
        // sign right when the value falls (xb < xf).
        const double optical = (t1 - t0) / dx * (lengthOverUnit / double(pieces));
        const double a = 1.0 - std::exp(-(optical > 0 ? optical : 0.0));
        const double dtau = t1 - t0;
        if (a > 0 && (dtau > 0 || dtau < 0)) {
            const double w = t * a / dtau;
            r += w * (c1[0] - c0[0]);
            g += w * (c1[1] - c0[1]);
            b += w * (c1[2] - c0[2]);
        }
        t *= 1.0 - a;
        t0 = t1;
        c0[0] = c1[0], c0[1] = c1[1], c0[2] = c1[2];
    }
    out[0] = float(r), out[1] = float(g), out[2] = float(b), out[3] = float(1.0 - t);
}

} // namespace vx::hd
