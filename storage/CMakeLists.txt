add_library(vx_storage STATIC
  dtype.cpp
  hdf5_util.cpp
  chunk_index.cpp
  volume_hdf5.cpp
  hdf5_chunk_reads.cpp
  hdf5_writer.cpp
  volume_raw.cpp
  volume_open.cpp
  volume_nrrd.cpp
  nrrd_header.cpp
  npy.cpp
  posix_file.cpp
  volume_npy.cpp
  value_range.cpp
  synthetic.cpp
  store_reader.cpp
  codec.cpp
  chunk_memory.cpp
  brick_writer.cpp
  brick_pyramid.cpp
  xdmf.cpp
  progress.cpp
)
target_include_directories(vx_storage PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vx_storage
  PUBLIC vx_pipeline TBB::tbb
  PRIVATE hdf5::hdf5 nlohmann_json::nlohmann_json vx_warnings vx_flags)
target_link_libraries(vx_storage PRIVATE zstd::libzstd_shared ZLIB::ZLIB)

add_subdirectory(h5zstd)
