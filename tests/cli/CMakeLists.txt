# Integration tests: drive the voxstream binary on generated volumes.
add_test(NAME cli_integration
  COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_cli.py $<TARGET_FILE:voxstream> ${CMAKE_CURRENT_BINARY_DIR}/scratch)
set_tests_properties(cli_integration PROPERTIES LABELS "cli" TIMEOUT 900)
add_test(NAME cli_store
  COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_store.py $<TARGET_FILE:voxstream> ${CMAKE_CURRENT_BINARY_DIR}/scratch_store)
set_tests_properties(cli_store PROPERTIES LABELS "cli;storage" TIMEOUT 900)
add_test(NAME cli_brick
  COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_brick.py $<TARGET_FILE:voxstream> ${CMAKE_CURRENT_BINARY_DIR}/scratch_brick)
set_tests_properties(cli_brick PROPERTIES LABELS "cli;storage" TIMEOUT 300)
add_test(NAME cli_profile
  COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_profile.py $<TARGET_FILE:voxstream> ${CMAKE_CURRENT_BINARY_DIR}/scratch_profile)
set_tests_properties(cli_profile PROPERTIES LABELS "cli" TIMEOUT 300)
add_test(NAME cli_compare
  COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_compare.py $<TARGET_FILE:voxstream> ${CMAKE_CURRENT_BINARY_DIR}/scratch_compare)
set_tests_properties(cli_compare PROPERTIES LABELS "cli" TIMEOUT 120)
