# gpu/hd: header-only math that both g++ and nvcc compile (ray setup, sampling, compositing).
add_library(vx_gpu_hd INTERFACE)
target_include_directories(vx_gpu_hd INTERFACE ${PROJECT_SOURCE_DIR})

# gpu/cuda: device code, built only with VOXSTREAM_CUDA.
add_library(vx_gpu STATIC device_query.cpp)
target_link_libraries(vx_gpu PUBLIC vx_gpu_hd vx_pipeline PRIVATE vx_warnings vx_flags)
if(VOXSTREAM_CUDA)
  target_sources(vx_gpu PRIVATE cuda/device.cu cuda/caster.cu)
  # --fmad=false: every brick recomputes a ray's sample positions and must get the same bits
  # (half-open ownership, DESIGN.md), as -ffp-contract=off does for host code.
  target_compile_options(vx_gpu PRIVATE $<$<COMPILE_LANGUAGE:CUDA>:--fmad=false -lineinfo --expt-relaxed-constexpr>)
  target_compile_definitions(vx_gpu PUBLIC VX_HAVE_CUDA=1)
  target_link_libraries(vx_gpu PUBLIC CUDA::cudart_static)
  set_target_properties(vx_gpu PROPERTIES CUDA_SEPARABLE_COMPILATION OFF)
endif()
