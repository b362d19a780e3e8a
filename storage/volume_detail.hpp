/// @file storage/volume_detail.hpp
/// @brief Internal to storage/: the HDF5, raw, NRRD and .npy back-ends behind openVolume/createVolume,
///        and the temporary-file helpers both writers share. Host compilers only.
#pragma once

#include <cstddef>
#include <filesystem>
#include <memory>
#include <span>
#include <string>

#include "storage/volume.hpp"

namespace vx::storage::detail {

/// @throw vx::InputError naming file or file:dataset (see openVolume).
std::unique_ptr<VolumeSource> openHdf5Volume(const std::string& file, const std::string& dataset,
                                             const std::string& name);
/// path is a raw file or a ".json" sidecar.
std::unique_ptr<VolumeSource> openRawVolume(const std::string& path, const OpenOptions& options,
                                            const std::string& name);
/// path is a NRRD file: attached header (.nrrd) or detached (.nhdr naming its data file);
/// raw or gzip encoding. @throw vx::InputError naming the header or data file.
std::unique_ptr<VolumeSource> openNrrdVolume(const std::string& path, const std::string& name);
/// path is a NumPy .npy file holding a C-order 3-D array of shape (z, y, x), memory-mapped.
/// @throw vx::InputError naming the file.
std::unique_ptr<VolumeSource> openNpyVolume(const std::string& path, const std::string& name);
/// Reverses the byte order of each elemSize-byte value in data (big-endian files -> host order).
void byteSwapInPlace(std::span<std::byte> data, std::size_t elemSize) noexcept;
/// True when the file starts with the HDF5 signature (used to explain a missing ":/dataset").
bool looksLikeHdf5(const std::string& path) noexcept;
/// "f.h5: an HDF5 file needs a dataset path, e.g. f.h5:/density (datasets: /a, /b)".
[[noreturn]] void throwMissingDatasetPath(const std::string& file);

std::unique_ptr<VolumeWriter> createHdf5Volume(const std::string& file, const std::string& dataset,
                                               const VolumeInfo& info);
std::unique_ptr<VolumeWriter> createRawVolume(const std::string& path, const VolumeInfo& info);

/// The contract of VolumeSource::read(): the box lies inside dims and dst holds it exactly
/// (VX_CHECK, these guard memory). Returns false for an empty box (nothing to read).
bool checkReadBox(const VolumeInfo& info, const Index3& lo, const Index3& count, std::span<float> dst);

/// Checks that target's folder exists and is writable.
/// @throw vx::InputError naming the folder.
void checkWritableFolder(const std::filesystem::path& target);
/// "<dir>/.<name>.tmp-<pid>": same folder, so rename() is atomic.
std::filesystem::path temporaryPath(const std::filesystem::path& target);
/// Validates a writer's VolumeInfo (dims, spacing, origin, value range).
/// @throw vx::InputError naming what.
void checkWriterInfo(const VolumeInfo& info, const std::string& what);
/// Validates spacing (finite, > 0), origin (finite), value range (finite, lo <= hi).
/// @throw vx::InputError naming what.
void checkGeometry(const VolumeInfo& info, const std::string& what);

} // namespace vx::storage::detail
