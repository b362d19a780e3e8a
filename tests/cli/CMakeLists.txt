# Integration tests: drive the voxstream binary on generated volumes.
add_test(NAME cli_integration
  COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_cli.py $<TARGET_FILE:voxstream> ${CMAKE_CURRENT_BINARY_DIR}/scratch)
set_tests_properties(cli_integration PROPERTIES LABELS "cli" TIMEOUT 900)
