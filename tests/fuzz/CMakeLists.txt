# Fuzz targets (tests/fuzz/fuzz_*.cpp, one LLVMFuzzerTestOneInput each) and their inputs:
# corpus/<target>/ holds small seeds, regressions/<target>/ every input that once crashed.
#  - Every build: fuzz_replay_<target> runs the target on both folders (CTest fuzz_<target>,
#    label fuzz), so the regressions stay fixed with any compiler, sanitized under asan.
#  - VOXSTREAM_FUZZ=ON (the fuzz preset, clang): fuzz_<target> is the libFuzzer binary,
#    with ASan and UBSan; tools/fuzz runs each for a bounded time.
set(VX_FUZZ_TARGETS transfer_function camera_file nrrd_header raw_sidecar npy_header store_metadata chunk_decode cli_args)
# Targets that split their input with libFuzzer's FuzzedDataProvider.h (a header of clang's,
# Debian package libclang-rt-14-dev), which g++ builds find here.
set(_vx_fdp_targets store_metadata chunk_decode cli_args)
file(GLOB _vx_clang_includes /usr/lib/llvm-*/lib/clang/*/include /usr/lib/clang/*/include)
find_path(VOXSTREAM_FUZZED_DATA_PROVIDER_DIR fuzzer/FuzzedDataProvider.h HINTS ${_vx_clang_includes})
if(VOXSTREAM_FUZZED_DATA_PROVIDER_DIR)
  # The header alone, copied: that folder also holds clang's own stddef.h, immintrin.h, ...
  configure_file(${VOXSTREAM_FUZZED_DATA_PROVIDER_DIR}/fuzzer/FuzzedDataProvider.h
                 ${CMAKE_CURRENT_BINARY_DIR}/fdp/fuzzer/FuzzedDataProvider.h COPYONLY)
else()
  message(STATUS "voxstream: fuzzer/FuzzedDataProvider.h not found (libclang-rt-14-dev): "
                 "no replay tests for ${_vx_fdp_targets}")
  list(REMOVE_ITEM VX_FUZZ_TARGETS ${_vx_fdp_targets})
endif()

# The few stages sources the targets need (TF, transfer table, camera and camera files, frame plan), compiled
# here so that a fuzz build need not build the renderer or the GPU library.
add_library(vx_fuzz_stages STATIC
  ${PROJECT_SOURCE_DIR}/stages/transfer_function.cpp
  ${PROJECT_SOURCE_DIR}/stages/transfer_function_builtins.cpp
  ${PROJECT_SOURCE_DIR}/stages/transfer_table.cpp
  ${PROJECT_SOURCE_DIR}/stages/camera.cpp
  ${PROJECT_SOURCE_DIR}/stages/camera_file.cpp
  ${PROJECT_SOURCE_DIR}/stages/frame_plan.cpp)
target_include_directories(vx_fuzz_stages PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vx_fuzz_stages PUBLIC vx_storage vx_gpu_hd vx_pipeline TBB::tbb
  PRIVATE nlohmann_json::nlohmann_json EXPAT::EXPAT vx_warnings vx_flags)

foreach(t IN LISTS VX_FUZZ_TARGETS)
  set(corpus ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${t})
  set(regressions ${CMAKE_CURRENT_SOURCE_DIR}/regressions/${t})
  add_executable(fuzz_replay_${t} fuzz_main.cpp fuzz_${t}.cpp)
  target_link_libraries(fuzz_replay_${t} PRIVATE vx_fuzz_stages vx_storage vx_warnings vx_flags)
  if(t STREQUAL "cli_args")
    target_link_libraries(fuzz_replay_${t} PRIVATE vx_cli_values)
  endif()
  if(t IN_LIST _vx_fdp_targets)
    target_include_directories(fuzz_replay_${t} SYSTEM PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/fdp)
  endif()
  add_test(NAME fuzz_${t} COMMAND fuzz_replay_${t} ${corpus} ${regressions})
  set_tests_properties(fuzz_${t} PROPERTIES LABELS "fuzz" TIMEOUT 300)
  if(VOXSTREAM_FUZZ)
    add_executable(fuzz_${t} fuzz_${t}.cpp)
    target_link_libraries(fuzz_${t} PRIVATE vx_fuzz_stages vx_storage vx_warnings vx_flags)
    if(t STREQUAL "cli_args")
      target_link_libraries(fuzz_${t} PRIVATE vx_cli_values)
    endif()
    target_link_options(fuzz_${t} PRIVATE -fsanitize=fuzzer)
  endif()
endforeach()
if(VOXSTREAM_FUZZ)
  list(TRANSFORM VX_FUZZ_TARGETS PREPEND fuzz_ OUTPUT_VARIABLE _vx_fuzzers)
  add_custom_target(fuzz_all DEPENDS ${_vx_fuzzers})
endif()
list(TRANSFORM VX_FUZZ_TARGETS PREPEND fuzz_replay_ OUTPUT_VARIABLE _vx_replayers)
add_custom_target(fuzz_replay_all DEPENDS ${_vx_replayers})
