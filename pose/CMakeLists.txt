# cullnet_pose: meshes, camera, EPnP, proposals, confidence, metrics (double precision).
file(GLOB_RECURSE CULLNET_POSE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(CULLNET_POSE_SOURCES)
  add_library(cullnet_pose ${CULLNET_POSE_SOURCES})
  add_library(cullnet::pose ALIAS cullnet_pose)
  target_include_directories(cullnet_pose PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
                                                 $<INSTALL_INTERFACE:include/cullnet>)
  target_link_libraries(cullnet_pose PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX
                                     PRIVATE assimp::assimp nanoflann::nanoflann nlohmann_json::nlohmann_json
                                             $<BUILD_INTERFACE:cullnet_flags>)
endif()
