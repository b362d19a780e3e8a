add_library(vx_stages STATIC
  transfer_function.cpp
  transfer_function_builtins.cpp
  image_io.cpp
  camera.cpp
  camera_file.cpp
  frame_plan.cpp
  transfer_table.cpp
  render.cpp
  reference.cpp
  max_error.cpp
  memory_budget.cpp
  technique.cpp
  render_stats.cpp
  cpu/dvr_packet.cpp
  cpu/ray_table.cpp
)
target_include_directories(vx_stages PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vx_stages
  PUBLIC vx_pipeline vx_storage vx_gpu TBB::tbb nlohmann_json::nlohmann_json
  PRIVATE PNG::PNG EXPAT::EXPAT vx_warnings vx_flags)

# The AVX-512 packet loop (marchJobs16): its own translation unit with AVX-512 enabled,
# chosen at run time (stages::packetLanes), so the binary still runs on AVX2-only CPUs.
include(CheckCXXCompilerFlag)
set(VX_AVX512_FLAGS -mavx512f -mavx512vl -mavx512dq -mavx512bw)
string(REPLACE ";" " " VX_AVX512_FLAG_STRING "${VX_AVX512_FLAGS}")
check_cxx_compiler_flag("${VX_AVX512_FLAG_STRING}" VX_HAVE_AVX512_FLAGS)
if(VX_HAVE_AVX512_FLAGS AND CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  target_sources(vx_stages PRIVATE cpu/dvr_packet_avx512.cpp)
  set_source_files_properties(cpu/dvr_packet_avx512.cpp PROPERTIES COMPILE_OPTIONS "${VX_AVX512_FLAGS}")
  target_compile_definitions(vx_stages PUBLIC VX_HAVE_DVR_PACKET16=1)
endif()
