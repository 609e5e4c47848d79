# MPI tests (tests/CMakeLists.txt includes this folder only when MPI is found): small
# programs run under `mpirun -np 2` on one machine.
if(NOT TARGET cullnet_pipeline)
  return()
endif()

set(CULLNET_MPIRUN ${MPIEXEC_EXECUTABLE} ${MPIEXEC_NUMPROC_FLAG} 2)
execute_process(COMMAND ${MPIEXEC_EXECUTABLE} --version OUTPUT_VARIABLE CULLNET_MPIEXEC_VERSION
                ERROR_QUIET TIMEOUT 20)
if(CULLNET_MPIEXEC_VERSION MATCHES "Open MPI|OpenRTE")
  # CI runs as root; two ranks may share fewer cores.
  list(APPEND CULLNET_MPIRUN --oversubscribe --allow-run-as-root)
endif()
# Open MPI keeps some of its allocations until exit: no leak report from them.
set(CULLNET_MPI_TEST_ENV OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
                         ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 OMP_NUM_THREADS=1)

add_executable(test_mpi_collectives collectives_test.cpp)
target_link_libraries(test_mpi_collectives PRIVATE cullnet_pipeline GTest::gtest cullnet_flags)
add_test(NAME mpi.collectives COMMAND ${CULLNET_MPIRUN} $<TARGET_FILE:test_mpi_collectives>)

add_executable(mpi_watchdog watchdog.cpp)
target_link_libraries(mpi_watchdog PRIVATE cullnet_pipeline cullnet_flags)
# Must fail (non-zero exit; hang: with the watchdog's message), well before ctest's timeout.
set(CULLNET_EXPECT_FAILURE sh ${CMAKE_CURRENT_SOURCE_DIR}/expect_failure.sh)
add_test(NAME mpi.watchdog_hang
         COMMAND ${CULLNET_EXPECT_FAILURE}
                 "MPI_Iallreduce (gradient message 1: 4000 bytes) did not complete within 2 s on rank 0 of 2"
                 ${CULLNET_MPIRUN} $<TARGET_FILE:mpi_watchdog> hang)
add_test(NAME mpi.watchdog_rank_dies
         COMMAND ${CULLNET_EXPECT_FAILURE} "mpi_watchdog: rank 1 exits at step 2"
                 ${CULLNET_MPIRUN} $<TARGET_FILE:mpi_watchdog> die)

set_tests_properties(mpi.collectives mpi.watchdog_hang mpi.watchdog_rank_dies PROPERTIES
  ENVIRONMENT "${CULLNET_MPI_TEST_ENV}" LABELS mpi TIMEOUT 120 PROCESSORS 2 RUN_SERIAL ON)

# Compares two tensor files (weights after 1-process and 2-rank training).
add_executable(mpi_compare_weights compare_weights.cpp)
target_link_libraries(mpi_compare_weights PRIVATE cullnet_nn cullnet_flags)

# 2 ranks of train-kpn == 1 process with the same global batch and --micro-batch, and a
# resumed 2-rank run continues the same trajectory.
if(TARGET cullnet)
  add_test(NAME mpi.train_kpn_equivalence
           COMMAND sh ${CMAKE_CURRENT_SOURCE_DIR}/train_kpn_equivalence.sh $<TARGET_FILE:cullnet>
                   $<TARGET_FILE:mpi_compare_weights> ${CMAKE_CURRENT_BINARY_DIR}/train_kpn_equivalence
                   ${CULLNET_MPIRUN})
  set_tests_properties(mpi.train_kpn_equivalence PROPERTIES ENVIRONMENT "${CULLNET_MPI_TEST_ENV}"
                       LABELS mpi TIMEOUT 300 PROCESSORS 2 RUN_SERIAL ON)
endif()
