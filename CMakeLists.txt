cmake_minimum_required(VERSION 3.25)

# nvcc lives outside PATH on many machines (Debian's CUDA packages, the NVIDIA runfile);
# point CMake at the usual place before languages are probed.
if(NOT DEFINED CMAKE_CUDA_COMPILER AND NOT DEFINED ENV{CUDACXX} AND EXISTS /usr/local/cuda/bin/nvcc)
  set(CMAKE_CUDA_COMPILER /usr/local/cuda/bin/nvcc CACHE FILEPATH "CUDA compiler")
endif()

project(voxstream VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)

# ---- optional parts: ON when their toolkit is found, explicit when set by the user ----
include(CheckLanguage)
check_language(CUDA)
if(CMAKE_CUDA_COMPILER)
  set(_vx_cuda_default ON)
else()
  set(_vx_cuda_default OFF)
endif()
find_package(MPI COMPONENTS CXX QUIET)
if(MPI_CXX_FOUND)
  set(_vx_mpi_default ON)
else()
  set(_vx_mpi_default OFF)
endif()
option(VOXSTREAM_CUDA "Build the CUDA backend (gpu/cuda)" ${_vx_cuda_default})
option(VOXSTREAM_MPI "Build the MPI transport" ${_vx_mpi_default})
option(VOXSTREAM_TESTS "Build the tests" ${PROJECT_IS_TOP_LEVEL})
option(VOXSTREAM_WERROR "Treat warnings as errors" OFF)
# x86-64-v3 (AVX2, FMA) runs on every machine this project targets (the dev machines, CI,
# the GPU hosts); set to "native" for a local build or "" for the compiler's baseline.
set(VOXSTREAM_HOST_ARCH "x86-64-v3" CACHE STRING "-march= for host code (empty: compiler default)")

if(VOXSTREAM_CUDA)
  enable_language(CUDA)
  find_package(CUDAToolkit REQUIRED)
  if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES OR CMAKE_CUDA_ARCHITECTURES STREQUAL "52")
    # sm_90 SASS plus compute_90 PTX: one architecture keeps CI's CUDA compile short.
    set(CMAKE_CUDA_ARCHITECTURES 90 CACHE STRING "CUDA architectures" FORCE)
  endif()
  # CMake 3.25 does not know nvcc 13's C++20 flag; device code needs only C++17.
  set(CMAKE_CUDA_STANDARD 17)
  set(CMAKE_CUDA_STANDARD_REQUIRED ON)
endif()
if(VOXSTREAM_MPI)
  find_package(MPI REQUIRED COMPONENTS CXX)
endif()

# ---- dependencies: Debian packages through CMake config / Find modules ----
find_package(Threads REQUIRED)
find_package(TBB REQUIRED)
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(zstd CONFIG REQUIRED)
find_package(ZLIB REQUIRED)
find_package(PNG REQUIRED)
find_package(EXPAT REQUIRED) # ParaView camera files (.pvcc)
find_package(CLI11 CONFIG REQUIRED)
find_package(nlohmann_json 3 CONFIG REQUIRED)
if(VOXSTREAM_TESTS)
  find_package(doctest CONFIG REQUIRED)
endif()
# Python tests and scripts need Debian's numpy/h5py, which pyenv interpreters lack.
set(VOXSTREAM_PYTHON /usr/bin/python3 CACHE FILEPATH "Python with numpy and h5py for tests")

# ---- warnings and flags as targets, never global ----
add_library(vx_warnings INTERFACE)
target_compile_options(vx_warnings INTERFACE
  $<$<COMPILE_LANGUAGE:CXX>:-Wall -Wextra -Wpedantic -Wshadow -Wno-unused-parameter>
  $<$<AND:$<BOOL:${VOXSTREAM_WERROR}>,$<COMPILE_LANGUAGE:CXX>>:-Werror>)
add_library(vx_flags INTERFACE)
# Contraction off: every brick recomputes a ray's sample positions and must get the same bits,
# or half-open sample ownership (DESIGN.md) would take a sample twice or not at all.
target_compile_options(vx_flags INTERFACE $<$<COMPILE_LANGUAGE:CXX>:-ffp-contract=off>)
if(VOXSTREAM_HOST_ARCH)
  target_compile_options(vx_flags INTERFACE $<$<COMPILE_LANGUAGE:CXX>:-march=${VOXSTREAM_HOST_ARCH}>)
endif()

add_subdirectory(pipeline)
add_subdirectory(gpu)
add_subdirectory(storage)
add_subdirectory(stages)
add_subdirectory(tools)
if(VOXSTREAM_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

message(STATUS "voxstream: CUDA=${VOXSTREAM_CUDA} MPI=${VOXSTREAM_MPI} tests=${VOXSTREAM_TESTS} arch=${VOXSTREAM_HOST_ARCH}")
