# The generic MapReduce library: knows nothing about volumes (DESIGN.md).
add_library(vx_pipeline STATIC
  error.cpp
  trace.cpp
  transport.cpp
  launch.cpp
  atomic_file.cpp
)
target_include_directories(vx_pipeline PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vx_pipeline PUBLIC TBB::tbb Threads::Threads PRIVATE vx_warnings vx_flags)

# MPI transport: only with VOXSTREAM_MPI; launch.cpp then picks it when a launcher started us.
if(VOXSTREAM_MPI)
  target_sources(vx_pipeline PRIVATE mpi_transport.cpp)
  target_link_libraries(vx_pipeline PUBLIC MPI::MPI_CXX)
  target_compile_definitions(vx_pipeline PUBLIC VX_HAVE_MPI=1)
endif()
