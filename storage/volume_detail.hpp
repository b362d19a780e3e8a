/// @file storage/volume_detail.hpp
/// @brief Internal to storage/: the HDF5, raw, NRRD and .npy back-ends behind openVolume/createVolume,
///        and the checks they share. Host compilers only.
#pragma once

#include <bit>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <istream>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "pipeline/error.hpp"
#include "storage/volume.hpp"

namespace vx::storage::detail {

/// @throw vx::InputError naming file or file:dataset (see openVolume).
std::unique_ptr<VolumeSource> openHdf5Volume(const std::string& file, const std::string& dataset,
                                             const std::string& name, const OpenOptions& options);
/// path is a raw file or a ".json" sidecar.
std::unique_ptr<VolumeSource> openRawVolume(const std::string& path, const OpenOptions& options,
                                            const std::string& name);
/// path is a NRRD file: attached header (.nrrd) or detached (.nhdr naming its data file);
/// raw or gzip encoding. @throw vx::InputError naming the header or data file.
std::unique_ptr<VolumeSource> openNrrdVolume(const std::string& path, const std::string& name,
                                             const OpenOptions& options);
/// path is a NumPy .npy file holding a C-order 3-D array of shape (z, y, x), read with pread.
/// @throw vx::InputError naming the file.
std::unique_ptr<VolumeSource> openNpyVolume(const std::string& path, const std::string& name);

/// A NRRD header as read, before any data file is opened (storage/volume_nrrd.cpp).
enum class NrrdEncoding : std::uint8_t { Raw, Gzip };
struct NrrdHeader {
    std::string what; ///< the header file, for messages
    std::optional<DType> dtype;
    std::optional<int> dimension;
    std::optional<Index3> sizes;
    std::optional<std::endian> endian;
    std::optional<NrrdEncoding> encoding;
    std::optional<Vec3d> spacings;
    std::optional<Vec3d> directions; ///< diagonals of "space directions" (negative: a flipped axis)
    Vec3d origin{0.0, 0.0, 0.0};
    std::int64_t byteSkip = 0;
    std::int64_t lineSkip = 0;
    std::optional<std::filesystem::path> dataName; ///< detached data: "data file" as written
    std::optional<std::filesystem::path> dataFile; ///< dataName resolved against the header's folder (see referencedFile)
    std::int64_t headerEnd = -1;                   ///< attached data: first byte after the blank line
};
/// Parses the header at the start of `in`; path names it in messages and anchors a relative
/// "data file". detachedName: a .nhdr, which must name its data file. On return the required
/// fields are present and sizes and geometry are checked (checkedVoxelCount, checkGeometry).
/// @throw vx::InputError naming path.
NrrdHeader parseNrrdHeader(std::istream& in, const std::filesystem::path& path, bool detachedName);

/// info with each axis of negative spacing mirrored: positive spacing, the origin at what was
/// the far end (the NRRD reader reads such an axis back to front).
VolumeInfo unflipped(const VolumeInfo& info);

/// A raw volume's JSON sidecar as read (storage/volume_raw.cpp).
struct RawSidecar {
    std::filesystem::path path;    ///< the sidecar itself
    std::filesystem::path rawName; ///< "file" as written
    std::filesystem::path rawFile; ///< rawName resolved against the sidecar's folder (see referencedFile)
    std::optional<Index3> dims;
    std::optional<DType> dtype;
    Vec3d spacing{1.0, 1.0, 1.0};
    Vec3d origin{0.0, 0.0, 0.0};
    std::optional<std::pair<double, double>> valueRange;
};
/// Parses sidecar JSON text; path names it in messages and anchors a relative "file". Checks
/// what it holds: dims (checkedVoxelCount, with the dtype when given), spacing, origin and
/// value range (checkGeometry). @throw vx::InputError naming path.
RawSidecar parseRawSidecar(std::string_view text, const std::filesystem::path& path);

/// Reverses the byte order of each elemSize-byte value in data (big-endian files -> host order).
void byteSwapInPlace(std::span<std::byte> data, std::size_t elemSize) noexcept;
/// True when the file starts with the HDF5 signature (used to explain a missing ":/dataset").
bool looksLikeHdf5(const std::string& path) noexcept;
/// "f.h5: an HDF5 file needs a dataset path, e.g. f.h5:/density (datasets: /a, /b)".
[[noreturn]] void throwMissingDatasetPath(const std::string& file);

std::unique_ptr<VolumeWriter> createHdf5Volume(const std::string& file, const std::string& dataset,
                                               const VolumeInfo& info, ExistingFile existing);
std::unique_ptr<VolumeWriter> createRawVolume(const std::string& path, const VolumeInfo& info);

/// The contract of VolumeSource::read(): the box lies inside dims and dst holds it exactly
/// (VX_CHECK, these guard memory). Returns false for an empty box (nothing to read).
bool checkReadBox(const VolumeInfo& info, const Index3& lo, const Index3& count, std::span<float> dst);

/// A file that `input` (a sidecar, a detached NRRD header, an HDF5 file with external storage)
/// refers to, `named` as written there: relative names resolve against input's folder. Unless
/// allowExternal, the file must lie inside that folder once symlinks are resolved.
/// @throw vx::InputError "<input>: refers to <file>, outside its folder ...".
std::filesystem::path referencedFile(const std::filesystem::path& input, const std::filesystem::path& named,
                                     bool allowExternal);
/// Validates a writer's VolumeInfo (dims, spacing, origin, value range).
/// @throw vx::InputError naming what.
void checkWriterInfo(const VolumeInfo& info, const std::string& what);
/// Geometry limits checkGeometry applies (the CLI holds --spacing and --origin to them too).
inline constexpr double kMinSpacing = 1e-100;
inline constexpr double kMaxCoordinate = 1e100;
/// Validates spacing (finite, in [kMinSpacing, kMaxCoordinate]), origin (finite, |o| <=
/// kMaxCoordinate), value range (finite, lo <= hi, inside float32's range).
/// @throw vx::InputError naming what.
void checkGeometry(const VolumeInfo& info, const std::string& what);

/// The z-slices a VolumeWriter has written (each exactly once, in any order, all of them
/// before commit). Not synchronized: the writer holds its own lock around it.
class WrittenSlices {
public:
    void reset(std::int64_t slices)
    {
        m_written.assign(static_cast<std::size_t>(slices), 0);
        m_count = 0;
    }
    void mark(std::int64_t z0, std::int64_t nz)
    {
        for (std::int64_t z = z0; z < z0 + nz; ++z) {
            std::uint8_t& w = m_written[static_cast<std::size_t>(z)];
            m_count += w == 0 ? 1 : 0;
            w = 1;
        }
    }
    /// @throw vx::Error "<target>: commit after writing K of N z-slices" unless all were.
    void checkComplete(const std::string& target) const
    {
        if (m_count != std::int64_t(m_written.size()))
            throw Error(target + ": commit after writing " + std::to_string(m_count) + " of " + std::to_string(m_written.size()) +
                        " z-slices");
    }

private:
    std::vector<std::uint8_t> m_written;
    std::int64_t m_count = 0;
};

} // namespace vx::storage::detail
