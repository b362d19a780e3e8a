# The CUDA backend's tests: they need a device, and report skipped (not passed) without one.
add_executable(test_gpu test_cuda_render.cpp)
target_link_libraries(test_gpu PRIVATE doctest::doctest vx_stages vx_storage vx_warnings vx_flags)
add_test(NAME test_gpu COMMAND test_gpu)
set_tests_properties(test_gpu PROPERTIES LABELS gpu SKIP_RETURN_CODE 77)
