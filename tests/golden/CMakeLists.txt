# Fixed renders whose image bits are recorded (label golden): a change meant to keep every
# image keeps this green; see test_golden_images.py for rewriting the digests.
if(VOXSTREAM_MPI)
  set(_vx_golden_mpirun ${MPIEXEC_EXECUTABLE})
else()
  set(_vx_golden_mpirun "-")
endif()
add_test(NAME golden_images
  COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_golden_images.py $<TARGET_FILE:voxstream> ${_vx_golden_mpirun}
          ${CMAKE_CURRENT_BINARY_DIR}/scratch)
set_tests_properties(golden_images PROPERTIES LABELS "golden" TIMEOUT 600
  ENVIRONMENT "OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1")
