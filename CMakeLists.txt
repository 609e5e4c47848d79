cmake_minimum_required(VERSION 3.25)
project(cullnet VERSION 0.1.0 LANGUAGES CXX)

# ---------------------------------------------------------------------------
# Options
option(CULLNET_NATIVE "Compile for the building machine's CPU (-march=native)" ON)
option(CULLNET_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(CULLNET_BUILD_TESTS "Build the GoogleTest suites" ON)
option(CULLNET_BUILD_BENCH "Build the Google Benchmark programs" ON)
option(CULLNET_WERROR "Treat warnings in the project's own code as errors" ON)
option(CULLNET_MPI "Data-parallel training over MPI when MPI is found" ON)
# The two robustness builds of scripts/test.sh (docs/robustness.md), both with clang:
option(CULLNET_FUZZ "Only the libraries the loaders need and the libFuzzer targets (tests/fuzz), with ASan + UBSan" OFF)
option(CULLNET_TSAN "Build with ThreadSanitizer (with clang's libomp, whose libarcher annotates OpenMP)" OFF)
# Precompiled headers (the standard library, Eigen and, for the tests, GoogleTest) in every
# target: CI's sanitized and TSan builds use them (scripts/test.sh; docs/robustness.md, "CI
# time"). Off by default, so that the Release build still checks that each file includes
# what it uses.
option(CULLNET_PCH "Precompiled headers in every library and test target" OFF)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

# ---------------------------------------------------------------------------
# Dependencies: Debian packages only (scripts/install-deps.sh installs them).
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED)
# OpenCV for image files only (core + imgcodecs). Debian ships its CMake config only in
# the all-modules libopencv-dev, so the two libraries are found directly.
find_path(CULLNET_OPENCV_INCLUDE_DIR opencv2/imgcodecs.hpp PATH_SUFFIXES opencv4 REQUIRED)
find_library(CULLNET_OPENCV_CORE opencv_core REQUIRED)
find_library(CULLNET_OPENCV_IMGCODECS opencv_imgcodecs REQUIRED)
add_library(cullnet_opencv_io INTERFACE)
target_include_directories(cullnet_opencv_io SYSTEM INTERFACE ${CULLNET_OPENCV_INCLUDE_DIR})
target_link_libraries(cullnet_opencv_io INTERFACE ${CULLNET_OPENCV_IMGCODECS} ${CULLNET_OPENCV_CORE})
find_package(assimp REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(nanoflann REQUIRED)
find_package(MPI COMPONENTS CXX QUIET)

# Flags every project target gets (not the dependencies).
add_library(cullnet_flags INTERFACE)
target_compile_options(cullnet_flags INTERFACE -Wall -Wextra -Wno-unused-parameter)
if(CULLNET_WERROR)
  target_compile_options(cullnet_flags INTERFACE -Werror)
endif()
# Clang (the fuzz and TSan builds): sources silence GCC-only warnings by pragma
# (-Wmaybe-uninitialized), which clang does not know.
target_compile_options(cullnet_flags INTERFACE $<$<CXX_COMPILER_ID:Clang>:-Wno-unknown-warning-option>)
if(CULLNET_NATIVE)
  target_compile_options(cullnet_flags INTERFACE -march=native)
  # GCC 12 reports a false -Wmaybe-uninitialized inside avx512fintrin.h (`__m512d __Y = __Y`)
  # whenever Eigen packs a dynamic double GEMM with AVX-512 (pose/ and its tests).
  target_compile_options(cullnet_flags INTERFACE $<$<CXX_COMPILER_ID:GNU>:-Wno-maybe-uninitialized>)
endif()
if(CULLNET_SANITIZE)
  target_compile_options(cullnet_flags INTERFACE -fsanitize=address,undefined -fno-omit-frame-pointer
                                                 -fno-sanitize-recover=undefined)
  target_link_options(cullnet_flags INTERFACE -fsanitize=address,undefined)
  # At -O1 GCC 12 reports false -Wuninitialized inside its own avx512fintrin.h when Eigen's
  # AVX-512 GEMM is inlined; the Release build keeps the warning as an error.
  target_compile_options(cullnet_flags INTERFACE $<$<CXX_COMPILER_ID:GNU>:-Wno-uninitialized>)
  # Clang at -O1 (scripts/test.sh builds the sanitized suite with clang) runs no loop
  # vectorizer, so every `#pragma omp simd` hint reports "loop not vectorized".
  target_compile_options(cullnet_flags INTERFACE $<$<CXX_COMPILER_ID:Clang>:-Wno-pass-failed>)
endif()
if(CULLNET_FUZZ OR CULLNET_TSAN)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "CULLNET_FUZZ and CULLNET_TSAN need clang (-DCMAKE_CXX_COMPILER=clang++)")
  endif()
endif()
if(CULLNET_FUZZ)
  # fuzzer-no-link: coverage instrumentation for libFuzzer; the targets link its main.
  target_compile_options(cullnet_flags INTERFACE -fsanitize=fuzzer-no-link,address,undefined
                                                 -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  target_link_options(cullnet_flags INTERFACE -fsanitize=address,undefined)
endif()
if(CULLNET_TSAN)
  target_compile_options(cullnet_flags INTERFACE -fsanitize=thread -fno-omit-frame-pointer)
  target_link_options(cullnet_flags INTERFACE -fsanitize=thread)
endif()
# Eigen: no assertion overhead in Release, and never let Eigen spawn its own threads
# (we partition work over OpenMP ourselves and call single-threaded GEMMs).
target_compile_definitions(cullnet_flags INTERFACE EIGEN_DONT_PARALLELIZE $<$<CONFIG:Release>:EIGEN_NO_DEBUG>)

# ---------------------------------------------------------------------------
# Libraries, programs, tests, benchmarks. Each folder owns its CMakeLists.txt.
add_subdirectory(nn)        # cullnet_nn: tensors, layers, networks, tensor files
add_subdirectory(pose)      # cullnet_pose: geometry, EPnP, proposals, metrics
add_subdirectory(render)    # cullnet_render: rasteriser, patches, renderer, overlays
add_subdirectory(data)      # cullnet_data: dataset readers, synthesis, augmentation, loader
if(CULLNET_FUZZ)
  # The fuzz build is -O0 for its compile time (scripts/build-fuzz.sh), but EPnP and the
  # pose refinement that every LINEMOD label goes through are Eigen code that -O0 makes
  # about 100x slower: fuzz_linemod ran 0.3 inputs/s.
  target_compile_options(cullnet_pose PRIVATE -O1)
  # The fuzz targets need no more than the readers: skip pipeline, programs, tests, install.
  add_subdirectory(tests/fuzz)
  return()
endif()
add_subdirectory(pipeline)  # cullnet_pipeline: training, inference (PoseEstimator), evaluation
# Data-parallel training over MPI (pipeline/distributed.h): on when MPI is found.
if(CULLNET_MPI AND MPI_CXX_FOUND AND TARGET cullnet_pipeline)
  target_link_libraries(cullnet_pipeline PRIVATE MPI::MPI_CXX)
  target_compile_definitions(cullnet_pipeline PUBLIC CULLNET_HAVE_MPI)
endif()

# Everything, for the programs, tests and benchmarks.
add_library(cullnet_all INTERFACE)
foreach(lib cullnet_nn cullnet_pose cullnet_render cullnet_data cullnet_pipeline)
  if(TARGET ${lib})
    target_link_libraries(cullnet_all INTERFACE ${lib})
  endif()
endforeach()
if(NOT CULLNET_TSAN)  # the TSan build is for the threaded tests only
  add_subdirectory(apps)
endif()

if(CULLNET_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()
if(CULLNET_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()

if(CULLNET_PCH)
  set(CULLNET_PCH_HEADERS <algorithm> <array> <cmath> <cstdint> <functional> <map> <memory>
      <sstream> <stdexcept> <string> <vector> <Eigen/Core> <Eigen/Dense>)
  foreach(t cullnet_nn cullnet_pose cullnet_render cullnet_data cullnet_pipeline cullnet)
    if(TARGET ${t})
      target_precompile_headers(${t} PRIVATE ${CULLNET_PCH_HEADERS})
    endif()
  endforeach()
  foreach(suite nn models pose render data pipeline cli)  # tests/CMakeLists.txt
    if(TARGET test_${suite})
      target_precompile_headers(test_${suite} PRIVATE ${CULLNET_PCH_HEADERS} <gtest/gtest.h>)
    endif()
  endforeach()
endif()

# Installation and the find_package(cullnet) package config (cmake/install.cmake).
include(cmake/install.cmake)
