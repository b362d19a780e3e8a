/// @file stages/max_error.hpp
/// @brief `--max-error E`: model no more than the scene needs. Picks the cheapest step and
///        level of detail whose error against the reference, measured on a downscaled frame
///        of the same view, stays under E. Host compilers only.
///
/// E bounds the 99th percentile over pixels of the per-pixel error (largest channel
/// difference of the premultiplied RGBA, 1 = full scale), the figure the accuracy tests hold
/// the defaults to. The per-pixel error distribution of a view hardly changes with the image
/// size (a smaller frame casts a subset of the same rays, each through the same sample grid
/// relative to the volume), so a frame of at most kCalibrationPixels on its long side predicts
/// the full one; a margin (kCalibrationMargin) covers what it does not.
///
/// Cost: the calibration frame is as large as kCalibrationRenders renders of the full frame at
/// the options' step allow (counting a reference sample, with the exact transfer function in
/// double, as kReferenceSampleCost of the renderer's, and every candidate), at most
/// calibrationPixels on its long side and at least kMinCalibrationPixels on each (or the
/// frame's own); so above a few thousand pixels calibrating costs a bounded multiple of one
/// render, whatever the frame size.
///
/// Search: for each level of detail from the coarsest, steps from the largest down until one
/// meets margin * E (error grows with the step); among the (level, step) pairs that meet it,
/// the one whose calibration frame took the fewest samples (plus voxels assembled). Early
/// termination may cost up to 1 - ert on its own, so ert is raised to at least 1 - E / 4
/// (a quarter of the budget; 0.999 for E = 1/255). Jitter and pre-integration stay as the
/// options say and are part of what is measured.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "stages/render.hpp"
#include "storage/volume.hpp"

namespace vx::stages {

inline constexpr int kCalibrationPixels = 128;
inline constexpr int kMinCalibrationPixels = 16;
inline constexpr double kCalibrationRenders = 8;
/// The exact transfer function, in double, per sample (with an interpolation in a perceptual
/// color space for diverging maps) against the renderer's one table lookup: the reference's
/// samples are worth tens of the renderer's.
inline constexpr double kReferenceSampleCost = 32;
inline constexpr double kCalibrationMargin = 0.75;

/// One candidate measured on the calibration frame.
struct MaxErrorTrial {
    double step = 0;
    int lod = 0;
    double p99 = 0, maxAbs = 0, rmse = 0;
    std::int64_t samples = 0;
};

struct MaxErrorChoice {
    double step = 0;                ///< chosen RenderOptions::step
    int lod = 0;                    ///< chosen RenderOptions::lod (0 without a store)
    double ert = 1;                 ///< RenderOptions::ert to render with: max(options.ert, 1 - E / 4)
    bool met = false;               ///< false: no candidate met the bound; the most accurate one is chosen
    MaxErrorTrial measured;         ///< the chosen candidate's calibration figures
    int width = 0, height = 0;      ///< the calibration frame
    double referenceMs = 0, totalMs = 0;
    std::int64_t referenceSamples = 0; ///< the reference's, on the calibration frame
    std::vector<MaxErrorTrial> trials; ///< every candidate measured, in order
};

/// The step candidates, largest (cheapest) first, in units of the smallest spacing.
std::vector<double> maxErrorSteps();

/// Calibrates options (camera, TF, mode, ert, jitter, preintegrate, store) for maxError.
/// Renders on one rank (a LocalTransport), whatever the process's transport.
/// @throw vx::InputError for maxError outside (0, 1], or when the reference cannot hold the
///        volume (renderReference's limit).
/// calibrationPixels: the calibration frame's long side (tests use smaller ones).
MaxErrorChoice chooseForMaxError(const storage::VolumeSource& volume, const RenderOptions& options, double maxError,
                                 int calibrationPixels = kCalibrationPixels);

/// "step 1.5, lod 1: p99 0.8/255 (max 3.1/255) on 128x128 against the reference, 12 candidates, 2.1 s"
std::string describe(const MaxErrorChoice& c);

} // namespace vx::stages
