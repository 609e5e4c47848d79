# The `cullnet` command-line program: one file per sub-command in apps/cullnet/.
file(GLOB CULLNET_APP_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cullnet/*.cpp)
add_executable(cullnet ${CULLNET_APP_SOURCES})
target_link_libraries(cullnet PRIVATE cullnet_all CLI11::CLI11 nlohmann_json::nlohmann_json cullnet_flags)
