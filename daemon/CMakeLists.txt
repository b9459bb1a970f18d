# daemon: calibd and calibctl. The only layer that owns threads, sockets, files, logging
# and systemd notification.
file(GLOB CALIBD_DAEMON_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
list(FILTER CALIBD_DAEMON_SOURCES EXCLUDE REGEX ".*_main\\.cpp$")
add_library(calibd_daemon STATIC ${CALIBD_DAEMON_SOURCES})
target_link_libraries(calibd_daemon PUBLIC calibd_core calibd_drivers spdlog::spdlog
                      PkgConfig::SYSTEMD Threads::Threads)
target_compile_definitions(calibd_daemon PUBLIC CALIBD_VERSION="${PROJECT_VERSION}")

add_executable(calibd calibd_main.cpp)
target_link_libraries(calibd PRIVATE calibd_daemon)
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/calibctl_main.cpp)
  add_executable(calibctl calibctl_main.cpp)
  target_link_libraries(calibctl PRIVATE calibd_daemon)
  install(TARGETS calibctl RUNTIME DESTINATION bin)
endif()
install(TARGETS calibd RUNTIME DESTINATION bin)
