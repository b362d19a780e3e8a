# One doctest executable per area (STYLE.md habit 13); integration tests drive the binary.
# Each TEST_CASE is a CTest test of its own, "<executable>/<case title>" (doctest_discover_tests
# lists them after each build), so that ctest -j spreads an area's cases over the cores and
# names the case that failed; every one carries the area's labels.
include(doctest)
function(vx_add_doctest name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS;LABELS" ${ARGN})
  add_executable(${name} ${PROJECT_SOURCE_DIR}/tests/doctest_main.cpp ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE doctest::doctest ${ARG_LIBS} vx_warnings vx_flags)
  target_compile_definitions(${name} PRIVATE VX_TEST_DATA_DIR="${CMAKE_CURRENT_BINARY_DIR}")
  # (a case title with ';' would be cut in two: CMake lists)
  doctest_discover_tests(${name} TEST_PREFIX "${name}/")
  if(ARG_LABELS)
    # Set by a script CTest reads after the discovered list (doctest's PROPERTIES would split a
    # list of labels into property names and values).
    set(labels_script "${CMAKE_CURRENT_BINARY_DIR}/${name}_labels.cmake")
    file(WRITE "${labels_script}"
      "if(${name}_TESTS)\n  set_tests_properties(\${${name}_TESTS} PROPERTIES LABELS \"${ARG_LABELS}\")\nendif()\n")
    set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES "${labels_script}")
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
add_subdirectory(tools)
add_subdirectory(cli)
add_subdirectory(golden) # recorded image bits of fixed renders (label golden)
add_subdirectory(hostile) # hostile input files through the binary (label hostile)
add_subdirectory(gpu) # CUDA backend (label gpu): skipped without a device
if(VOXSTREAM_MPI)
  add_subdirectory(mpi) # MPI tests: mpirun at 1..4 ranks (label mpi)
endif()
