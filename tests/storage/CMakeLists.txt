vx_add_doctest(test_storage SOURCES test_volume_io.cpp test_synthetic.cpp LIBS vx_storage hdf5::hdf5 LABELS storage)
