# cullnet_data
file(GLOB_RECURSE CULLNET_DATA_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(CULLNET_DATA_SOURCES)
  add_library(cullnet_data ${CULLNET_DATA_SOURCES})
  add_library(cullnet::data ALIAS cullnet_data)
  target_include_directories(cullnet_data PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
                                               $<INSTALL_INTERFACE:include/cullnet>)
  target_link_libraries(cullnet_data PUBLIC cullnet_render cullnet_pose cullnet_nn nlohmann_json::nlohmann_json
                                   PRIVATE cullnet_opencv_io $<BUILD_INTERFACE:cullnet_flags>)
endif()
