vx_add_doctest(test_tools SOURCES test_cli_values.cpp LIBS vx_cli_values LABELS cli)

# docs/BENCHMARKS.md is generated from tools/bench/results: a result committed without the
# document regenerated (tools/bench/report) fails here.
add_test(NAME benchmarks_document COMMAND ${VOXSTREAM_PYTHON} ${PROJECT_SOURCE_DIR}/tools/bench/report --check)
set_tests_properties(benchmarks_document PROPERTIES LABELS "tools")
