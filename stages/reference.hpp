/// @file stages/reference.hpp
/// @brief The ground truth for every error figure (`render --reference`), and the image error
///        metrics `voxstream compare` and the accuracy tests use. Host compilers only.
///
/// The reference renders with the same ray-cast core (gpu/hd/raycast.hpp) and the same camera
/// and conventions as stages::render, with every approximation that buys speed turned off:
/// - double precision throughout (rays, sample positions, interpolation, compositing);
/// - the whole volume as one brick (read into memory as float, sampled in double), so no
///   ownership, no apron, no level of detail, no empty-space skipping;
/// - step = options.step / 8;
/// - no early termination (options.ert is ignored);
/// - the exact transfer function: TransferFunction::color/alpha evaluated in double at every
///   sample (no table), with the opacity correction 1 - (1 - a)^(len / unit) computed per
///   segment from its true length.
/// MIP takes the largest sample on the same (finer) grid of points, colored through the
/// exact transfer function, alpha 1 where the ray meets the volume.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "stages/image_io.hpp"
#include "stages/render.hpp"
#include "storage/volume.hpp"

namespace vx::stages {

/// The largest float copy of a volume the reference accepts by default (4 GiB).
inline constexpr std::uint64_t kReferenceMaxBytes = std::uint64_t(4) << 30;

/// How much finer than options.step the reference samples.
inline constexpr double kReferenceStepDivisor = 8.0;

/// Renders options.camera as the reference. Uses options.technique, camera, transferFunction,
/// tfRange, step, opacityUnit, spacing and origin; ignores ert, brickSize, lod, skipEmpty,
/// packets, store and the rank settings. Parallel over image rows (oneTBB).
/// stats: valueRange, samples (evaluated), bytesAssembled (the float copy), wallMs.
/// @throw vx::InputError when the float copy of the volume exceeds maxBytes, or for bad
///        options (one line, as render's).
RenderResult renderReference(const storage::VolumeSource& volume, const RenderOptions& options,
                             std::uint64_t maxBytes = kReferenceMaxBytes);

/// The reference image before it is rounded to float (same layout as ImageRGBA).
struct ImageRGBA64 {
    int width = 0;
    int height = 0;
    std::vector<double> rgba;
};

/// renderReference's composite in double (what tests of its exactness read).
ImageRGBA64 renderReferenceDouble(const storage::VolumeSource& volume, const RenderOptions& options,
                                  std::uint64_t maxBytes = kReferenceMaxBytes, RenderStats* stats = nullptr);

/// Error of image `test` against image `ref` (same shape), in absolute units (1 = full scale).
/// Channels are R, G, B, A of the premultiplied float images.
struct ImageError {
    int width = 0, height = 0;
    double rmse = 0;                        ///< over every pixel and channel
    double psnr = 0;                        ///< dB, peak 1: 10 log10(1 / MSE); +inf when identical
    std::array<double, 4> rmseChannel{};    ///< per channel
    std::array<double, 4> maxAbsChannel{};  ///< per channel
    double maxAbs = 0;                      ///< over every pixel and channel
    std::array<double, 4> p99Channel{};     ///< 99th percentile of |error| per channel, over pixels
    double p99 = 0;                         ///< 99th percentile over pixels of the pixel's max channel error
    std::int64_t nonFinite = 0;             ///< values that are NaN/Inf in either image (counted as error 1)
};

/// @throw vx::InputError when the shapes differ (naming both shapes).
ImageError compareImages(const ImageRGBA& test, const ImageRGBA& ref);

/// Per-pixel max abs channel error of test vs ref, as a heat map (alpha 1): black (0) through
/// purple, red and yellow to white (scale and above). scale <= 0: the largest error found
/// (an all-zero difference is black).
ImageRGBA errorHeatMap(const ImageRGBA& test, const ImageRGBA& ref, double scale = 0);

} // namespace vx::stages
