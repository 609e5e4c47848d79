# Google Benchmark programs: bench/<name>.cpp -> bench_<name>.
file(GLOB CULLNET_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
foreach(src ${CULLNET_BENCH_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(bench_${name} ${src})
  target_link_libraries(bench_${name} PRIVATE cullnet_all benchmark::benchmark cullnet_flags)
endforeach()
