# One doctest executable per area (STYLE.md habit 13); integration tests drive the binary.
function(vx_add_doctest name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS;LABELS" ${ARGN})
  add_executable(${name} ${PROJECT_SOURCE_DIR}/tests/doctest_main.cpp ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE doctest::doctest ${ARG_LIBS} vx_warnings vx_flags)
  target_compile_definitions(${name} PRIVATE VX_TEST_DATA_DIR="${CMAKE_CURRENT_BINARY_DIR}")
  add_test(NAME ${name} COMMAND ${name})
  if(ARG_LABELS)
    set_tests_properties(${name} PROPERTIES LABELS "${ARG_LABELS}")
  endif()
endfunction()

# The fuzz preset builds only the fuzz targets (clang, libFuzzer; see tests/fuzz).
option(VOXSTREAM_FUZZ "Build the libFuzzer targets of tests/fuzz (clang) instead of the other tests" OFF)
add_subdirectory(fuzz) # every build: the fuzz corpora replayed as tests (label fuzz)
if(VOXSTREAM_FUZZ)
  return()
endif()

add_subdirectory(pipeline)
add_subdirectory(storage)
add_subdirectory(stages)
add_subdirectory(cli)
add_subdirectory(golden) # recorded image bits of fixed renders (label golden)
add_subdirectory(hostile) # hostile input files through the binary (label hostile)
add_subdirectory(gpu) # CUDA backend (label gpu): skipped without a device
if(VOXSTREAM_MPI)
  add_subdirectory(mpi) # MPI tests: mpirun at 1..4 ranks (label mpi)
endif()
