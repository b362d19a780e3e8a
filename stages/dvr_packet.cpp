/// @file stages/dvr_packet.cpp
/// @brief The run-time choice between the AVX2 and the AVX-512 packet loops. Host compilers.
#include "stages/dvr_packet.hpp"

#include <atomic>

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

std::atomic<int>& lanesInUse() noexcept
{
    static std::atomic<int> lanes{widestLanes()};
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
