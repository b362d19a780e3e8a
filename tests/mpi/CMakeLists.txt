# MPI tests (label "mpi"): the MapReduce library across ranks, and `mpirun voxstream render`.
# CI runs as root, which Open MPI refuses without these; --oversubscribe lets 4 ranks run on 2 cores.
set(VX_MPI_TEST_ENV "OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1;OMPI_MCA_rmaps_base_oversubscribe=1")

add_executable(test_mpi_mapreduce test_mpi_mapreduce.cpp)
target_link_libraries(test_mpi_mapreduce PRIVATE doctest::doctest vx_pipeline vx_warnings vx_flags)
foreach(np 1 2 3 4)
  add_test(NAME mpi_mapreduce_np${np}
    COMMAND ${MPIEXEC_EXECUTABLE} ${MPIEXEC_NUMPROC_FLAG} ${np} --oversubscribe ${MPIEXEC_PREFLAGS}
            $<TARGET_FILE:test_mpi_mapreduce> ${MPIEXEC_POSTFLAGS})
  set_tests_properties(mpi_mapreduce_np${np} PROPERTIES LABELS "mpi" TIMEOUT 120 ENVIRONMENT "${VX_MPI_TEST_ENV}")
endforeach()

add_test(NAME mpi_render
  COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_mpi_render.py $<TARGET_FILE:voxstream>
          ${MPIEXEC_EXECUTABLE} ${CMAKE_CURRENT_BINARY_DIR}/scratch)
set_tests_properties(mpi_render PROPERTIES LABELS "mpi" TIMEOUT 900 ENVIRONMENT "${VX_MPI_TEST_ENV}")
