vx_add_doctest(test_pipeline SOURCES test_mapreduce.cpp test_partition.cpp test_trace.cpp test_atomic_file.cpp test_error.cpp LIBS vx_pipeline LABELS pipeline)
