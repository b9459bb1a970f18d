cmake_minimum_required(VERSION 3.25)
project(calibd VERSION 0.1.0 LANGUAGES CXX)

# One library per layer: core -> drivers -> daemon, beside them the protocol (shared by the
# daemon and calibctl) and the runtime pieces the programs share. A target links only what
# it names, so an include that breaks the dependency rule fails to build.
# See ARCHITECTURE.md for the "may use / may not use" table.

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "" FORCE)
endif()
# Debug information is written compressed (-gz, in the objects and the programs): the tree
# links some 130 test programs against the static core, 12 GB with plain debug information
# and about a quarter of that compressed. gdb, valgrind and addr2line read it as it is.
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-gz CALIBD_COMPILER_HAS_GZ)
if(CALIBD_COMPILER_HAS_GZ)
  add_compile_options(-gz)
  add_link_options(-gz)
endif()
include(GNUInstallDirs)
# Warnings for calibd's own targets (target_compile_options(... PRIVATE ${CALIBD_WARNINGS})),
# not for every target a parent project might add.
set(CALIBD_WARNINGS -Wall -Wextra -Wno-unused-parameter)

option(CALIBD_BUILD_TESTS "Build the test suite" ON)
option(CALIBD_BUILD_BENCH "Build the benchmarks" ON)

find_package(PkgConfig REQUIRED)
# aruco (ChArUco detection, core/charuco_detector.h) is in Debian's libopencv-contrib-dev.
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs calib3d features2d aruco)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3 REQUIRED)
find_package(spdlog REQUIRED)
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)
pkg_check_modules(MICROHTTPD REQUIRED IMPORTED_TARGET libmicrohttpd)
pkg_check_modules(MOSQUITTO REQUIRED IMPORTED_TARGET libmosquitto)
find_package(Threads REQUIRED)

add_subdirectory(core)
add_subdirectory(drivers)
add_subdirectory(protocol)
add_subdirectory(runtime)
add_subdirectory(daemon)
add_subdirectory(commands)
add_subdirectory(ctl)
add_subdirectory(tools)
add_subdirectory(systemd)

# The installed CMake package: find_package(calibd) gives calibd::core (headers under
# include/calibd). tests/package builds a consumer against it.
include(CMakePackageConfigHelpers)
install(EXPORT calibdTargets NAMESPACE calibd:: FILE calibdTargets.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/calibd)
configure_package_config_file(cmake/calibdConfig.cmake.in
                              ${PROJECT_BINARY_DIR}/calibdConfig.cmake
                              INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/calibd)
write_basic_package_version_file(${PROJECT_BINARY_DIR}/calibdConfigVersion.cmake
                                 COMPATIBILITY SameMinorVersion)
install(FILES ${PROJECT_BINARY_DIR}/calibdConfig.cmake ${PROJECT_BINARY_DIR}/calibdConfigVersion.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/calibd)

if(CALIBD_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()
if(CALIBD_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()
