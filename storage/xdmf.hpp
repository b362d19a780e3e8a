/// @file storage/xdmf.hpp
/// @brief The XDMF 3 sidecar of a brick store (STORE.xdmf beside STORE.h5), so ParaView and
///        VisIt open every level of the same data. Host compilers only.
#pragma once

#include <span>
#include <string>
#include <string_view>

#include "storage/brick_store.hpp"
#include "storage/volume.hpp"

namespace vx::storage {

/// XDMF 3 text with one uniform Grid per level ("level0", "level1", ...): Topology
/// 3DCoRectMesh of Dimensions "nz ny nx", Geometry ORIGIN_DXDYDZ (origin and spacing in z y x
/// order), and one scalar node Attribute named `attribute` read from HDF5
/// "<h5FileName>:/levels/K". h5FileName is taken relative to the .xdmf file (pass the bare
/// file name so the pair can move together). Thread-safe, no I/O: the writer writes it as a
/// pipeline::AtomicFile beside the store.
std::string brickStoreXdmf(std::string_view h5FileName, std::string_view attribute, DType dtype,
                           std::span<const LevelGeometry> levels);

} // namespace vx::storage
