/// @file stages/cpu/mappers.hpp
/// @brief The CPU backend's mapper of each technique: RayMapper for every technique but DVR,
///        whose hand-vectorized DvrMapper implements the same cast. Host compilers only.
#pragma once

#include "stages/cpu/dvr_mapper.hpp"
#include "stages/cpu/ray_mapper.hpp"

namespace vx::stages {

template <class Tech>
struct CpuMapperOf {
    using type = RayMapper<Tech>;
};
template <>
struct CpuMapperOf<hd::Dvr> {
    using type = DvrMapper;
};
template <class Tech>
using CpuMapper = typename CpuMapperOf<Tech>::type;

} // namespace vx::stages
