/// @file stages/dvr_packet.cpp
/// @brief The run-time choice between the AVX2 and the AVX-512 packet loops. Host compilers.
#include "stages/dvr_packet.hpp"

#include <atomic>
#include <cstdlib>
#include <string_view>

namespace vx::stages {
namespace {

int widestLanes() noexcept
{
#if defined(VX_HAVE_DVR_PACKET16)
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx512dq") &&
        __builtin_cpu_supports("avx512bw"))
        return 16;
#endif
    return 8;
}

/// VOXSTREAM_PACKET_LANES=8 keeps the AVX2 loop where AVX-512 is there (to compare the two).
int initialLanes() noexcept
{
    const char* v = std::getenv("VOXSTREAM_PACKET_LANES");
    return v && std::string_view(v) == "8" ? 8 : widestLanes();
}

std::atomic<int>& lanesInUse() noexcept
{
    static std::atomic<int> lanes{initialLanes()};
    return lanes;
}

} // namespace

int packetLanes() noexcept { return lanesInUse().load(std::memory_order_relaxed); }

int setPacketLanes(int lanes) noexcept
{
    const int n = lanes >= 16 ? widestLanes() : 8;
    lanesInUse().store(n, std::memory_order_relaxed);
    return n;
}

} // namespace vx::stages
