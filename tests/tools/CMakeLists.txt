vx_add_doctest(test_tools SOURCES test_cli_values.cpp LIBS vx_cli_values LABELS cli)
