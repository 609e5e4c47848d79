# One GoogleTest executable per library folder: tests/<lib>/*.cpp -> test_<lib>.
# Tests may read data generated under the build tree; nothing from the machine.
include(GoogleTest)
set(CULLNET_TEST_SUITES nn models pose render data pipeline cli)
# The ThreadSanitizer build (scripts/tsan-tests.sh) compiles only the test files that run
# threads: the whole of test_nn and test_pipeline would double its build time.
set(CULLNET_TSAN_TEST_SOURCES nn/batchnorm2d_test.cpp nn/gemm_test.cpp nn/groupnorm_test.cpp
    nn/pooling_test.cpp nn/winograd_test.cpp pipeline/pose_estimator_test.cpp
    pipeline/replicas_test.cpp pipeline/train_cull_test.cpp)
if(CULLNET_TSAN)
  set(CULLNET_TEST_SUITES nn pipeline)
endif()
foreach(suite ${CULLNET_TEST_SUITES})
  file(GLOB CULLNET_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${suite}/*.cpp)
  if(CULLNET_TSAN)
    set(kept)
    foreach(f ${CULLNET_TEST_SOURCES})
      file(RELATIVE_PATH rel ${CMAKE_CURRENT_SOURCE_DIR} ${f})
      if(rel IN_LIST CULLNET_TSAN_TEST_SOURCES)
        list(APPEND kept ${f})
      endif()
    endforeach()
    set(CULLNET_TEST_SOURCES ${kept})
  endif()
  if(CULLNET_TEST_SOURCES)
    add_executable(test_${suite} ${CULLNET_TEST_SOURCES})
    target_include_directories(test_${suite} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
    target_link_libraries(test_${suite} PRIVATE cullnet_all GTest::gtest_main cullnet_flags)
    target_compile_definitions(test_${suite} PRIVATE
      CULLNET_SOURCE_DIR="${PROJECT_SOURCE_DIR}" CULLNET_TEST_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
    gtest_discover_tests(test_${suite} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS ${suite})
  endif()
endforeach()

# tests/cli runs the built `cullnet` program itself (fork/exec), so it needs its path.
if(TARGET test_cli)
  target_compile_definitions(test_cli PRIVATE CULLNET_PROGRAM="$<TARGET_FILE:cullnet>")
  add_dependencies(test_cli cullnet)
endif()

# Data-parallel training over MPI (pipeline/distributed.h): runs under mpirun.
if(MPI_CXX_FOUND AND CULLNET_MPI AND NOT CULLNET_TSAN)
  add_subdirectory(mpi)
endif()
