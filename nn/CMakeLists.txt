# cullnet_nn: tensors, layers, kernels, losses, optimiser, tensor files.
file(GLOB_RECURSE CULLNET_NN_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(cullnet_nn ${CULLNET_NN_SOURCES})
add_library(cullnet::nn ALIAS cullnet_nn)
target_include_directories(cullnet_nn PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
                                             $<INSTALL_INTERFACE:include/cullnet>)
target_link_libraries(cullnet_nn PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX
                                 PRIVATE $<BUILD_INTERFACE:cullnet_flags>)
# Eigen's object layout (alignment of fixed-size types) depends on the SIMD level, so a
# program using the installed library must compile for the same CPU features.
if(CULLNET_NATIVE)
  target_compile_options(cullnet_nn INTERFACE $<INSTALL_INTERFACE:-march=native>)
endif()
