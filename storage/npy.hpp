/// @file storage/npy.hpp
/// @brief NumPy .npy headers (format versions 1.0, 2.0 and 3.0): the one parser and writer,
///        for volumes (storage/volume_npy.cpp) and images (stages/image_io.cpp). Host
///        compilers only.
///
/// A .npy file is a preamble (magic "\x93NUMPY", version, header length), a Python dict
/// literal {'descr': ..., 'fortran_order': ..., 'shape': (...)} padded with spaces and '\n',
/// then the array's bytes. Error tier: everything wrong with a header is vx::InputError naming
/// the file (`what`). Thread-safe: no state.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "storage/volume.hpp"

namespace vx::storage::npy {

/// Bytes that tell a header's length (a 1.0 preamble has 10, 2.0 and 3.0 have 12).
inline constexpr std::size_t kPreambleBytes = 12;
/// A longer header dict is not an array's.
inline constexpr std::size_t kMaxHeaderBytes = 16u << 20;

struct Header {
    std::string descr;               ///< the dtype as NumPy spells it: '<f4', '|u1', '>u2'
    bool fortranOrder = false;
    std::vector<std::int64_t> shape; ///< slowest axis first; any length, entries as written
    std::size_t dataOffset = 0;      ///< the array's first byte in the file
};

/// Where the header that `prefix` starts ends (the first data byte): checks the magic, the
/// version and the header length against fileSize. prefix: the file's first
/// min(kPreambleBytes, fileSize) bytes.
std::size_t headerEnd(std::span<const std::byte> prefix, std::uint64_t fileSize, const std::string& what);

/// Parses a header from the file's first bytes (at least headerEnd() of them; more are
/// ignored). Structured dtypes (a list as 'descr') are refused here.
Header parseHeader(std::span<const std::byte> bytes, std::uint64_t fileSize, const std::string& what);

/// Reads the header of the open file fd of fileSize bytes (pread: fd's offset is untouched).
Header readHeader(int fd, std::uint64_t fileSize, const std::string& what);

/// The scalar dtype of descr ('<f4' -> F32 with swap false; '>u2' -> U16 with swap true).
/// @throw vx::InputError for dtypes voxstream does not read (i8, f2, complex, bool, ...).
DType scalarType(const std::string& descr, bool& swap, const std::string& what);

/// "(20, 30, 40)", "(385,)".
std::string shapeText(std::span<const std::int64_t> shape);

/// A format 1.0 header for a C-order array of descr and shape, padded (as NumPy pads) so that
/// the data starts at a multiple of 64 bytes.
std::string headerBytes(std::string_view descr, std::span<const std::int64_t> shape);

} // namespace vx::storage::npy
