/// @file storage/volume_spec.hpp
/// @brief Splitting a volume spec ("file.h5:/path" or a raw/sidecar path) into its parts.
///        Host compilers only.
#pragma once

#include <string>
#include <string_view>

namespace vx::storage {

/// A spec split at its first ":/": "f.h5:/a/b" -> {"f.h5", "/a/b"}; "vol.raw" -> {"vol.raw", ""}.
/// Without ":/", a spec whose text before a ':' is a file named as HDF5 (.h5, .hdf5, .hdf,
/// .he5, .nc) names the dataset after it from the root, as h5py does: "f.h5:ct" -> {"f.h5",
/// "/ct"}, unless the whole spec is an existing file.
struct VolumeSpec {
    std::string file;
    std::string dataset; ///< absolute HDF5 path, empty for raw inputs

    bool isHdf5() const noexcept { return !dataset.empty(); }
};

VolumeSpec splitVolumeSpec(std::string_view spec);

} // namespace vx::storage
