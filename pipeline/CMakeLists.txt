# cullnet_pipeline
file(GLOB_RECURSE CULLNET_PIPELINE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(CULLNET_PIPELINE_SOURCES)
  add_library(cullnet_pipeline ${CULLNET_PIPELINE_SOURCES})
  add_library(cullnet::pipeline ALIAS cullnet_pipeline)
  target_include_directories(cullnet_pipeline PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
                                               $<INSTALL_INTERFACE:include/cullnet>)
  target_link_libraries(cullnet_pipeline PUBLIC cullnet_data cullnet_render cullnet_pose cullnet_nn nlohmann_json::nlohmann_json
                                   PRIVATE cullnet_opencv_io $<BUILD_INTERFACE:cullnet_flags>)
endif()
