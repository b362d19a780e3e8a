/// @file stages/image_io.hpp
/// @brief Images out (and in, for tests and `compare`): PNG and NumPy .npy. Host compilers only.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace vx::pipeline {
class AtomicFile;
}

namespace vx::stages {

/// Premultiplied RGBA, float32, row 0 is the top row, x fastest: pixel (x, y) at
/// rgba[4 * (y * width + x) + c].
struct ImageRGBA {
    int width = 0;
    int height = 0;
    std::vector<float> rgba;

    ImageRGBA() = default;
    ImageRGBA(int w, int h) : width(w), height(h), rgba(std::size_t(w) * std::size_t(h) * 4, 0.0f) {}
};

enum class ImageFormat { PNG, NPY };

/// By extension: ".png" or ".npy" (case-insensitive).
/// @throw vx::InputError for any other extension, naming the path.
ImageFormat imageFormatFor(const std::string& path);

/// The background under a PNG; none: the PNG keeps the image's transparency (RGBA).
using Background = std::optional<std::array<float, 3>>;

/// Writes atomically (pipeline::AtomicFile): a failure or a signal leaves no file at path.
/// PNG over a background: 8-bit RGB, color = rgb + (1 - a) * background, rounded and clamped.
/// PNG without one: 8-bit RGBA with straight (not premultiplied) color, as PNG defines its
/// alpha: color = rgb / a where a > 0 (0 where a = 0), each channel rounded and clamped.
/// NPY: float32 array of shape (height, width, 4), premultiplied RGBA before the background.
/// @throw vx::InputError if the folder is missing or unwritable, vx::Error on write failure.
void writeImage(const std::string& path, const ImageRGBA& image, Background background);
/// As above, into file (its target's extension picks the format), which the caller commits
/// with the other outputs of its command.
void writeImage(pipeline::AtomicFile& file, const ImageRGBA& image, Background background);

/// Reads a float32 (height, width, 4) .npy written by writeImage (or NumPy, C order,
/// little-endian '<f4').
/// @throw vx::InputError naming the file when it is missing or of another shape/dtype.
ImageRGBA readNpyImage(const std::string& path);

} // namespace vx::stages
