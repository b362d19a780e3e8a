/// @file gpu/hd/config.hpp
/// @brief Host/device qualifiers shared by g++ and nvcc; every header in gpu/hd/ includes it
///        and must compile with both (no std::vector, strings, iostreams or exceptions).
#pragma once

#if defined(__CUDACC__)
#  define VX_HD __host__ __device__
#  define VX_HD_INLINE __host__ __device__ __forceinline__
#else
#  define VX_HD
#  define VX_HD_INLINE inline __attribute__((always_inline))
#endif
