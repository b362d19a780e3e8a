vx_add_doctest(test_stages
  SOURCES test_transfer_function.cpp test_image_io.cpp test_camera.cpp test_frame_plan.cpp test_render.cpp test_accuracy.cpp test_stability.cpp test_staging.cpp test_lighting.cpp test_memory_budget.cpp
  LIBS vx_stages vx_storage PNG::PNG
  LABELS stages)
target_compile_definitions(test_stages PRIVATE VX_TEST_SOURCE_DIR="${PROJECT_SOURCE_DIR}/tests")
