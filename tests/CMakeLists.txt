# One GoogleTest executable per library folder: tests/<lib>/*.cpp -> test_<lib>.
# Tests may read data generated under the build tree; nothing from the machine.
include(GoogleTest)
set(CULLNET_TEST_SUITES nn models pose render data pipeline cli)
foreach(suite ${CULLNET_TEST_SUITES})
  file(GLOB CULLNET_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${suite}/*.cpp)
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
if(MPI_CXX_FOUND AND CULLNET_MPI)
  add_subdirectory(mpi)
endif()
