# The generic MapReduce library: knows nothing about volumes (DESIGN.md).
add_library(vx_pipeline STATIC
  error.cpp
  trace.cpp
  transport.cpp
)
target_include_directories(vx_pipeline PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vx_pipeline PUBLIC TBB::tbb Threads::Threads PRIVATE vx_warnings vx_flags)
