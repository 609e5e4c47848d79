# An example program built against an INSTALLED cullnet (not part of the main build):
#   cmake --install build/release --prefix $HOME/.local
#   cmake -S apps/example -B build/example -DCMAKE_PREFIX_PATH=$HOME/.local
#   cmake --build build/example
cmake_minimum_required(VERSION 3.25)
project(cullnet_example LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(cullnet 0.1 REQUIRED)
add_executable(cullnet_example main.cpp)
target_link_libraries(cullnet_example PRIVATE cullnet::cullnet)
