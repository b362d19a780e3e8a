/// @file storage/xdmf.hpp
/// @brief The XDMF 3 sidecar of a brick store (STORE.xdmf beside STORE.h5), so ParaView and
///        VisIt open the store, and STORE.lodK.xdmf for its coarser levels. Host compilers only.
#pragma once

#include <filesystem>
#include <span>
#include <string>
#include <string_view>

#include "storage/brick_store.hpp"
#include "storage/volume.hpp"

namespace vx::storage {

/// The XDMF 3 file that describes level `level` of a store: STORE.xdmf for level 0,
/// STORE.lodK.xdmf for level K (xdmfPathOf). Each holds one Domain with one uniform Grid
/// ("levelK"), so ParaView loads one level as one image, never the levels as pieces of one
/// dataset: Topology 3DCoRectMesh of Dimensions "nz ny nx", Geometry ORIGIN_DXDYDZ (origin and
/// spacing in z y x order), and one scalar node Attribute named `attribute` read from HDF5
/// "<h5FileName>:/levels/K", declared in the type ParaView reads natively (u16 as UShort 2, not
/// as a 32-bit UInt). h5FileName is taken relative to the .xdmf file (pass the bare file name
/// so the pair can move together; ParaView resolves it against the .xdmf's folder whatever its
/// working directory). Thread-safe, no I/O: the writer writes it as a pipeline::AtomicFile
/// beside the store.
std::string brickStoreXdmf(std::string_view h5FileName, std::string_view attribute, DType dtype, const LevelGeometry& geometry,
                           int level);

/// True when text is what brickStoreXdmf writes for `level` of the store named h5FileName
/// (its HDF5 path names that store's /levels/K): a file the writer may replace or remove.
bool isBrickStoreXdmf(std::string_view text, std::string_view h5FileName, int level);

/// Where level `level`'s XDMF file of the store at `store` goes: STORE.xdmf for level 0,
/// STORE.lodK.xdmf for K >= 1 (the `render --lod K` of the same data).
std::filesystem::path xdmfPathOf(const std::filesystem::path& store, int level);

} // namespace vx::storage
