# libFuzzer targets (CULLNET_FUZZ=ON, clang, ASan + UBSan): one per loader of outside
# data, each linking only the library it reads with. scripts/test.sh runs each for a fixed
# number of inputs from the seed corpus that the make_fuzz_seeds programs write into
# <build>/fuzz_seeds (target fuzz_seeds); scripts/fuzz.sh runs one for longer.
# docs/robustness.md has the results.
set(CULLNET_FUZZ_NN_TARGETS tensor_file network_file darknet_weights)
set(CULLNET_FUZZ_DATA_TARGETS bop linemod mesh image)
foreach(t ${CULLNET_FUZZ_NN_TARGETS} ${CULLNET_FUZZ_DATA_TARGETS})
  add_executable(fuzz_${t} fuzz_${t}.cpp)
  target_link_options(fuzz_${t} PRIVATE -fsanitize=fuzzer)
endforeach()
foreach(t ${CULLNET_FUZZ_NN_TARGETS})
  target_link_libraries(fuzz_${t} PRIVATE cullnet_nn cullnet_flags)
endforeach()
target_link_libraries(fuzz_mesh PRIVATE cullnet_pose cullnet_flags)
foreach(t bop linemod image)
  target_link_libraries(fuzz_${t} PRIVATE cullnet_data cullnet_flags)
endforeach()

# Seeds: make_fuzz_seeds_nn needs only cullnet_nn, so that the tensor-file targets can
# run while the other libraries build (fuzz_seeds_nn); fuzz_seeds writes them all.
add_executable(make_fuzz_seeds_nn make_fuzz_seeds_nn.cpp)
target_link_libraries(make_fuzz_seeds_nn PRIVATE cullnet_nn cullnet_flags)
add_executable(make_fuzz_seeds make_fuzz_seeds.cpp)
target_link_libraries(make_fuzz_seeds PRIVATE cullnet_data cullnet_flags)
set(seeds ${CMAKE_BINARY_DIR}/fuzz_seeds)
add_custom_command(OUTPUT ${seeds}/nn.stamp
                   COMMAND make_fuzz_seeds_nn ${seeds}
                   COMMAND ${CMAKE_COMMAND} -E touch ${seeds}/nn.stamp
                   DEPENDS make_fuzz_seeds_nn
                   COMMENT "Writing the seed corpus of the tensor-file fuzz targets")
add_custom_command(OUTPUT ${seeds}/data.stamp
                   COMMAND make_fuzz_seeds ${seeds}
                   COMMAND ${CMAKE_COMMAND} -E touch ${seeds}/data.stamp
                   DEPENDS make_fuzz_seeds
                   COMMENT "Writing the seed corpus of the dataset fuzz targets")
add_custom_target(fuzz_seeds_nn ALL DEPENDS ${seeds}/nn.stamp)
add_custom_target(fuzz_seeds ALL DEPENDS ${seeds}/nn.stamp ${seeds}/data.stamp)
