add_library(vx_stages STATIC
  transfer_function.cpp
  image_io.cpp
  camera.cpp
  frame_plan.cpp
  transfer_table.cpp
  render.cpp
  reference.cpp
  max_error.cpp
)
target_include_directories(vx_stages PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vx_stages
  PUBLIC vx_pipeline vx_storage vx_gpu TBB::tbb
  PRIVATE PNG::PNG nlohmann_json::nlohmann_json vx_warnings vx_flags)
