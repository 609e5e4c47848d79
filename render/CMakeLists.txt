# cullnet_render: mask rasteriser, CullNet patches, shaded renderer, overlays.
file(GLOB_RECURSE CULLNET_RENDER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(CULLNET_RENDER_SOURCES)
  add_library(cullnet_render ${CULLNET_RENDER_SOURCES})
  add_library(cullnet::render ALIAS cullnet_render)
  target_include_directories(cullnet_render PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
                                                   $<INSTALL_INTERFACE:include/cullnet>)
  target_link_libraries(cullnet_render PUBLIC cullnet_pose cullnet_nn
                                       PRIVATE cullnet_opencv_io
                                               $<BUILD_INTERFACE:cullnet_flags>)
  # The rasteriser combines comparisons with bitwise & and | on purpose (branch-free
  # setup of every triangle); clang warns about that.
  if(CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    set_source_files_properties(mask_rasterizer.cpp PROPERTIES COMPILE_OPTIONS -Wno-bitwise-instead-of-logical)
  endif()
endif()
