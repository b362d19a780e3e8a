/// @file gpu/hd/fragment.hpp
/// @brief Ray fragments: the values the rendering mappers emit, flat and pointer-free so the
///        same bytes go device -> pinned host -> MPI -> sort without conversion. g++ and nvcc.
///
///   DvrFragment (24 bytes, 8-aligned)         MipFragment (8 bytes)
///   +0  u32 key    pixel y * width + x         +0 u32 key
///   +4  u32 seq    first owned segment index   +4 f32 value   max sample along the piece
///   +8  f32 r, g, b  premultiplied color
///   +20 f32 a        opacity of the piece
#pragma once

#include <cstdint>
#include <type_traits>

namespace vx::hd {

struct alignas(8) DvrFragment {
    std::uint32_t key;
    std::uint32_t seq;
    float r, g, b, a;
};
static_assert(std::is_trivially_copyable_v<DvrFragment> && sizeof(DvrFragment) == 24);

struct alignas(8) MipFragment {
    std::uint32_t key;
    float value;
};
static_assert(std::is_trivially_copyable_v<MipFragment> && sizeof(MipFragment) == 8);

} // namespace vx::hd
