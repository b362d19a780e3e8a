# HDF5 filter plugin for zstd (filter 32015): h5py, h5dump and ParaView read the brick store
# with HDF5_PLUGIN_PATH=<build>/lib/plugin. A MODULE (dlopen'ed by libhdf5) that links libzstd
# only: HDF5's headers at compile time, the host process's libhdf5 at run time.
add_library(h5zstd MODULE h5zstd.c)
target_include_directories(h5zstd PRIVATE $<TARGET_PROPERTY:hdf5::hdf5,INTERFACE_INCLUDE_DIRECTORIES>)
target_compile_definitions(h5zstd PRIVATE $<TARGET_PROPERTY:hdf5::hdf5,INTERFACE_COMPILE_DEFINITIONS>)
target_link_libraries(h5zstd PRIVATE zstd::libzstd_shared)
target_compile_options(h5zstd PRIVATE -Wall -Wextra $<$<BOOL:${VOXSTREAM_WERROR}>:-Werror>)
# Every symbol but the weak HDF5 ones must resolve at link time: a plugin that needs libhdf5
# to load would fail inside h5py, where libhdf5 is not in the global scope.
target_link_options(h5zstd PRIVATE -Wl,--no-undefined)
set_target_properties(h5zstd PROPERTIES
  PREFIX "lib"
  OUTPUT_NAME h5zstd
  C_VISIBILITY_PRESET hidden
  LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib/plugin)
install(TARGETS h5zstd LIBRARY DESTINATION lib/hdf5/plugin)
