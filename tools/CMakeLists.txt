# Option values as text (tools/cli_values.hpp), a library of its own so that the unit tests
# and the cli_args fuzz target take the parsers the binary takes.
add_library(vx_cli_values STATIC cli_values.cpp)
target_include_directories(vx_cli_values PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vx_cli_values PUBLIC vx_storage vx_pipeline CLI11::CLI11 PRIVATE vx_warnings vx_flags)

add_executable(voxstream
  voxstream.cpp
  cmd_make.cpp
  cmd_info.cpp
  cmd_render.cpp
  cmd_brick.cpp
  cmd_profile.cpp
  cmd_compare.cpp
  render_args.cpp
)
target_link_libraries(voxstream PRIVATE vx_cli_values vx_stages vx_storage vx_pipeline CLI11::CLI11
  nlohmann_json::nlohmann_json vx_warnings vx_flags)
target_compile_definitions(voxstream PRIVATE VOXSTREAM_VERSION="${PROJECT_VERSION}")
# The stores voxstream writes are zstd-filtered: the plugin that lets h5py, h5dump and ParaView
# read them (build/*/lib/plugin, HDF5_PLUGIN_PATH) is built with it, whatever target is asked for.
add_dependencies(voxstream h5zstd)

# The host's memcpy and zstd-decode ceilings per thread count (tools/bench/gpu runs it there).
add_executable(host-probe bench/host_probe.cpp)
target_include_directories(host-probe PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(host-probe PRIVATE vx_storage zstd::libzstd_shared Threads::Threads vx_warnings vx_flags)

if(VOXSTREAM_CUDA)
  # The card's ceilings for the GPU benchmark (tools/bench/gpu runs it on the GPU machine).
  add_executable(gpu-ceilings bench/gpu_ceilings.cu)
  target_include_directories(gpu-ceilings PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(gpu-ceilings PRIVATE vx_pipeline CUDA::cudart_static)
endif()
