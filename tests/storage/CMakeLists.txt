vx_add_doctest(test_storage SOURCES test_chunk_cache.cpp test_volume_io.cpp test_synthetic.cpp test_codec.cpp test_nrrd_npy.cpp test_brick_writer.cpp test_chunk_index.cpp test_posix_file.cpp LIBS vx_storage hdf5::hdf5 zstd::libzstd_shared ZLIB::ZLIB LABELS storage)

# The zstd plugin as h5py and h5dump load it; the test also checks that reads fail without it.
add_test(NAME h5zstd_plugin
  COMMAND ${VOXSTREAM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_h5zstd.py $<TARGET_FILE_DIR:h5zstd>)
set_tests_properties(h5zstd_plugin PROPERTIES
  ENVIRONMENT "HDF5_PLUGIN_PATH=$<TARGET_FILE_DIR:h5zstd>"
  LABELS storage)
