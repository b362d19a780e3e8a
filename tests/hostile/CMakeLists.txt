# Hostile input files (tests/hostile/test_hostile.py generates them) through the binary:
# one-line errors, exit status 2, no crash, hang or output. CI also runs this label under the
# asan preset (.ci/run).
add_test(NAME hostile_inputs
  COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_hostile.py $<TARGET_FILE:voxstream>
          ${CMAKE_CURRENT_BINARY_DIR}/scratch --summary ${CMAKE_CURRENT_BINARY_DIR}/hostile_summary.json)
# Under sanitizers: oneTBB's cancelled-graph cleanup trips UBSan's vptr check, and HDF5 leaks a
# cache entry when it gives up on a corrupt object header (ubsan.supp and lsan.supp say why).
set_tests_properties(hostile_inputs PROPERTIES LABELS "hostile" TIMEOUT 2400
  ENVIRONMENT "UBSAN_OPTIONS=suppressions=${CMAKE_CURRENT_SOURCE_DIR}/ubsan.supp:print_stacktrace=1:halt_on_error=1;LSAN_OPTIONS=suppressions=${CMAKE_CURRENT_SOURCE_DIR}/lsan.supp:print_suppressions=0")
