/// @file stages/frame_context.hpp
/// @brief The per-frame constants and shared per-pixel state that the casting of both backends
///        reads: hd::FrameParams plus what only the host needs. Host compilers only.
#pragma once

#include <atomic>
#include <cstdint>

#include "gpu/hd/frame.hpp"
#include "stages/camera.hpp"
#include "stages/frame_plan.hpp"
#include "stages/transfer_table.hpp"

namespace vx::stages {

/// Per-frame constants every mapper task reads: the flat hd::FrameParams the kernels take too
/// (rays: the host ray table), and the host's view of the same frame.
struct FrameContext : hd::FrameParams {
    const TransferTable* table = nullptr;
    float skipMargin = 0;  ///< widens value ranges in transparency tests (pre-integration: one table cell)
    /// The frame's camera and the volume's geometry (world = origin + index * spacing):
    /// footprints of the parts of bricks that clippedBox leaves. nullptr: none.
    const Camera* camera = nullptr;
    const VolumeGeometry* geometry = nullptr;
    bool skipEmpty = true;
    bool packets = true; ///< DVR: rays marched in packets where built (same bits as the scalar loop)
    int packetLanes = 8; ///< DVR packets: 8 (AVX2) or 16 (AVX-512, where widestPacketLanes() is 16)
    /// Terminating techniques: per pixel, offset u of the sample where some fragment reached
    /// ert (+inf: none yet). Written by the mapper, read by the source to leave occluded bricks
    /// unread.
    std::atomic<float>* opaqueU = nullptr;
    /// DVR with --ert-scope ray: per pixel, the product of the transmittances of the
    /// fragments this rank has finished so far and the end of the furthest of them
    /// (packFront); nullptr: early termination per fragment. See DvrMapper.
    std::atomic<std::uint64_t>* frontT = nullptr;

    /// Whether values in [lo, hi] (widened by skipMargin) get any opacity: false lets a brick
    /// or macrocell of that range be skipped.
    bool anyOpacity(float lo, float hi) const { return table->anyAlpha(lo - skipMargin, hi + skipMargin); }
};

/// What the mappers of one frame count (both backends).
struct MapperCounters {
    std::atomic<std::int64_t> samples{0};
    std::atomic<std::int64_t> bricksCast{0};
    std::atomic<std::int64_t> bricksEmpty{0};
};

} // namespace vx::stages
