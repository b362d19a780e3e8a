# Integration tests: drive the voxstream binary on generated volumes. Each script takes the
# binary and a scratch folder of its own (tests/cli/vxtest.py).
function(vx_add_cli_test name script labels timeout)
  add_test(NAME ${name}
    COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/${script} $<TARGET_FILE:voxstream> ${CMAKE_CURRENT_BINARY_DIR}/scratch_${name})
  set_tests_properties(${name} PROPERTIES LABELS "${labels}" TIMEOUT ${timeout})
endfunction()

vx_add_cli_test(cli_integration test_cli.py "cli" 900)
vx_add_cli_test(cli_store test_store.py "cli;storage" 900)
vx_add_cli_test(cli_brick test_brick.py "cli;storage" 300)
vx_add_cli_test(cli_profile test_profile.py "cli" 300)
vx_add_cli_test(cli_compare test_compare.py "cli" 120)
vx_add_cli_test(cli_accuracy test_accuracy_cli.py "cli" 300)
# ParaView 5.11 beside voxstream (pvpython): skipped, saying why, where it is not installed.
vx_add_cli_test(cli_paraview test_paraview.py "cli;paraview" 900)
vx_add_cli_test(cli_conventions test_conventions.py "cli" 300)
vx_add_cli_test(cli_limits test_limits.py "cli" 900)
