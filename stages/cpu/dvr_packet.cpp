/// @file stages/cpu/dvr_packet.cpp
/// @brief Which packet loops this CPU runs. Host compilers.
#include "stages/cpu/dvr_packet.hpp"

namespace vx::stages {

int widestPacketLanes() noexcept
{
#if defined(VX_HAVE_DVR_PACKET16)
    static const int lanes = [] {
        __builtin_cpu_init();
        return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx512dq") &&
                       __builtin_cpu_supports("avx512bw")
                   ? 16
                   : 8;
    }();
    return lanes;
#else
    return 8;
#endif
}

} // namespace vx::stages
